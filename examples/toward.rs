use drone_fw::controller::*;

/// Flies to the set-point: PD on position, damped for `k` in 0.5-3 (clamped to it).
#[derive(Debug, Default)]
pub struct Toward;

impl Controller for Toward {
    fn name(&self) -> &'static str { "toward" }
    fn update(&mut self, _t: Tick, s: &State, sp: &Setpoint, p: &Params, d: &mut Debug) -> Command {
        let Some(pos) = s.position_world_m else { return Command::Hover };
        let k = p.get_or("k", 1.0).clamp(0.5, 3.0);     // `set k 1.5` from the console
        let kd = 1.2 * k.sqrt();                          // damping that grows with k
        let v = s.velocity_world_m_s;
        let a = [
            k * (sp.position_world_m[0] - pos[0]) - kd * v[0],
            k * (sp.position_world_m[1] - pos[1]) - kd * v[1],
        ];
        d.publish("ax", a[0]);                            // shows up in telemetry
        let vz = 0.7 * (sp.position_world_m[2] - s.altitude_m); // height: P, damped
        adis_controllers::accel_to_command(s, &s.limits, a, vz, sp.yaw_rad)
    }
}
