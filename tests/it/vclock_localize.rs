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

#[test]
fn virtual_a_drone_flies_from_one_camera_to_the_next_on_the_servers_fixes() {
    rules::localize_camera_to_camera("loc-cross");
}

#[test]
fn virtual_localize_runs_30_cycles_a_second_with_a_fix_in_each() {
    rules::localize_counts("loc-counts");
}
