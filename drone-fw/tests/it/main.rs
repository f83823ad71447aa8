//! drone-fw's integration tests: the runtime in this process, over real sockets.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

mod console;
