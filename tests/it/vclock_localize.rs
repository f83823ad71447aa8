//! The localization server's figures on the virtual clock (tests/lab/vclock.rs): its
//! `ServerCore` with synthetic cameras over the simulated drone, feeding the flight core,
//! stepped by one clock. The rates and counts that the real-process tests (localize_sil.rs,
//! localize_cli.rs, flightlog_cli.rs) asserted on a shared machine's clock, exact here.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_tests::lab::vclock::rules;

#[test]
fn virtual_hover_on_the_servers_fixes_through_20_percent_loss() {
    rules::localize_hover_through_loss("loc-loss");
}

/// The rule can fail: through 50 % loss, 15 fixes a second reach the drone, not 21-27.
#[test]
#[should_panic(expected = "through the loss")]
fn virtual_the_loss_rule_fails_a_lossier_path() {
    rules::localize_hover_through("loc-loss50", 0.5);
}

#[test]
fn virtual_a_drone_flies_from_one_camera_to_the_next_on_the_servers_fixes() {
    rules::localize_camera_to_camera("loc-cross");
}

#[test]
fn virtual_localize_runs_30_cycles_a_second_with_a_fix_in_each() {
    rules::localize_counts("loc-counts");
}

/// The simulator's ground truth to a subscriber (the server's `sub`): one sample every 10 ms
/// of simulated time, for as long as the run (sim_net's real-time test asserted a 10 ms
/// median step on the wall clock).
#[test]
fn virtual_the_truth_stream_is_100_hz_of_simulated_time() {
    let mut lab = adis_tests::lab::vclock::VLab::start(
        "truth",
        adis_sim::SimParams::default(),
        "",
        adis::vlab::LinkProfile::IDEAL,
    );
    let server = lab.lab.server_addr();
    // The server's fix socket also gets the firmware's time exchange (its TimeRequests,
    // each answered and counted): not truth samples.
    let exchange =
        |lab: &adis_tests::lab::vclock::VLab| lab.lab.server().unwrap().stats().fix_time_replies;
    lab.run(1.0);
    let at_1_s = lab.lab.delivered_to(server) - exchange(&lab);
    lab.run(2.0);
    let in_2_s = lab.lab.delivered_to(server) - exchange(&lab) - at_1_s;
    assert!(exchange(&lab) >= 8, "{} time requests", exchange(&lab));
    // The server subscribes at its first cycle and again every second; the drone sends on
    // its 10 ms grid: 200 samples in 2 s, one either way for where the window cuts the grid.
    assert!(
        (199..=201).contains(&in_2_s),
        "{in_2_s} truth samples in 2 s"
    );
    assert_eq!(lab.lab.server().unwrap().stats().births, 1);
}
