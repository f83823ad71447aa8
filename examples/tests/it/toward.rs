use adis_controllers::Toward;
use drone_fw::testing::{Harness, Seconds};

#[test]
fn toward_steps_1_m_with_at_most_10_percent_overshoot() {
    let mut sim = Harness::new(Toward);
    sim.take_off();                                  // up to 1 m over (0, 0), then `start toward`
    sim.set_setpoint([1.0, 0.0, 1.0]);
    let trace = sim.run_for(Seconds(10.0));          // 10 s of virtual time, not of wall clock
    assert!(trace.overshoot([0.0, 0.0, 1.0], [1.0, 0.0, 1.0]) <= 0.10, "{}", trace.max_x());
    let settled = trace.settling_time_s([1.0, 0.0, 1.0], 0.05).expect("within 5 cm");
    assert!(settled <= 4.0, "settled after {settled} s");
}
