//! Writes the packets the navdata benchmarks compare with npm ar-drone, cut from the full fw 2.x
//! capture and re-emitted with their checksums:
//!
//! - `DEMO_OUT`: the demo-mode packet, only the Demo (tag 0) and VisionDetect (tag 16) options,
//!   the default `general:navdata_options` of demo mode (500 bytes);
//! - `NO27_OUT` (optional): every option but tag 27 (1904 bytes), which npm ar-drone 0.3.3
//!   parses to the end (it throws on the capture's 12-byte tag 27, read as a 216-byte GPS).
//!
//! `cargo run -p navdata --example make_demo_packet -- DEMO_OUT [NO27_OUT]`; bench/run.sh runs
//! it so that ar-drone parses the very bytes criterion measures (benches/navdata.rs builds the
//! same packets the same way).

use std::ffi::OsString;
use std::process::ExitCode;

use navdata::{NavOption, Navdata};

const FULL: &[u8] = include_bytes!("../tests/fixtures/navdata-full-fw2.bin");

fn packet_with(keep: impl Fn(&NavOption<'_>) -> bool) -> Result<Vec<u8>, navdata::Error> {
    let nav = Navdata::parse(FULL)?;
    let mut nav = nav.to_builder();
    nav.options.retain(|o| keep(o));
    let mut out = vec![0u8; nav.buffer_len()];
    let n = nav.emit(&mut out)?;
    out.truncate(n);
    Ok(out)
}

fn write(path: &OsString, keep: impl Fn(&NavOption<'_>) -> bool) -> Result<(), String> {
    let name = path.to_string_lossy();
    let bytes = packet_with(keep).map_err(|e| format!("cannot build {name}: {e}"))?;
    std::fs::write(path, &bytes).map_err(|e| format!("cannot write {name}: {e}"))?;
    println!("wrote {name} ({} bytes)", bytes.len());
    Ok(())
}

fn main() -> ExitCode {
    let args: Vec<OsString> = std::env::args_os().skip(1).collect();
    let (demo, no27) = match args.as_slice() {
        [demo] => (demo, None),
        [demo, no27] => (demo, Some(no27)),
        _ => {
            eprintln!("usage: make_demo_packet DEMO_OUT.bin [NO27_OUT.bin]");
            return ExitCode::from(2);
        }
    };
    let mut result = write(demo, |o| {
        matches!(o, NavOption::Demo(_) | NavOption::VisionDetect(_))
    });
    if let (Ok(()), Some(path)) = (&result, no27) {
        result = write(path, |o| o.tag() != 27);
    }
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{e}");
            ExitCode::FAILURE
        }
    }
}
