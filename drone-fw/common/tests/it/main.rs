//! adis-common's integration tests: one binary, a module per file.

mod units;
