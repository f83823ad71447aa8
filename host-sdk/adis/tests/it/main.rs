//! adis's integration tests (in process): the command grammar.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

mod command_props;
mod localize_check;
