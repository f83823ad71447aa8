//! The software-in-the-loop flights on the virtual clock (tests/lab/vclock.rs): the flight
//! core with the runtime's glue, flying the simulator on the fixes of a localization server
//! with one synthetic camera, commanded over the ADIS link; as `adis-fw` (loopback to the
//! drone) and as `adis fly` (a Wi-Fi-like link: 10-20 ms each way, 5 % loss). The figures
//! of the pass rules (RMS, sample and message counts, failsafe and emergency times) are
//! asserted here, exactly; the real-time flights (sil.rs, fly_sil.rs) check that the real
//! processes start, fly and land.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_tests::lab::vclock::rules;
use adis_tests::lab::Wifi;

#[test]
fn virtual_onboard_hover_within_10_cm_rms_for_60_s() {
    rules::hover("fw-hover", Wifi::NONE);
}

#[test]
fn virtual_host_hover_within_10_cm_rms_for_60_s() {
    rules::hover("fly-hover", Wifi::LAB);
}

#[test]
fn virtual_onboard_pid_position_hold() {
    rules::pid("fw-pid", Wifi::NONE);
}

#[test]
fn virtual_host_pid_position_hold() {
    rules::pid("fly-pid", Wifi::LAB);
}

#[test]
fn virtual_onboard_figure8_within_15_cm_for_95_percent() {
    rules::figure8("fw-figure8", Wifi::NONE);
}

#[test]
fn virtual_host_figure8_within_15_cm_for_95_percent() {
    rules::figure8("fly-figure8", Wifi::LAB);
}

#[test]
fn virtual_waypoint_missions_land_at_the_end() {
    rules::waypoints("fw-waypoints", Wifi::NONE);
    rules::waypoints("fly-waypoints", Wifi::LAB);
}

#[test]
fn virtual_failsafes_and_emergency() {
    rules::failsafes_and_emergency("fw-failsafes", Wifi::NONE);
    rules::failsafes_and_emergency("fly-failsafes", Wifi::LAB);
}

#[test]
fn virtual_navdata_and_battery_failsafes() {
    rules::navdata_and_battery_failsafes("fw-navdata", Wifi::NONE);
    rules::navdata_and_battery_failsafes("fly-navdata", Wifi::LAB);
}

#[test]
fn virtual_commands_survive_30_percent_loss_and_apply_exactly_once() {
    rules::commands_through_loss("fw-commands");
}

/// The rules can fail: in a 2.5 m/s wind with 1.5 m/s gusts the hover controller drifts
/// beyond its 10 cm.
#[test]
#[should_panic(expected = "RMS")]
fn virtual_hover_rule_fails_a_drone_blown_off_its_setpoint() {
    rules::hover_in(
        "fw-windy",
        Wifi::NONE,
        adis_sim::SimParams {
            start_position_world_m: [0.4, 0.3],
            wind: Some(adis_sim::Wind {
                mean_world_m_s: [2.5, 0.0, 0.0],
                gust_sigma_m_s: 1.5,
                gust_tau_s: 1.0,
            }),
            ..adis_sim::SimParams::default()
        },
    );
}
