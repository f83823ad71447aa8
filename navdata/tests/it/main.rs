//! navdata's integration tests: real captures, property tests of every parser, round trips.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

mod at_props;
mod clock_props;
mod fixtures;
mod key_file;
mod link_props;
mod navdata_props;
mod pave_props;
mod reliable_props;
