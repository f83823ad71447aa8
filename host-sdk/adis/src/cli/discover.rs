//! `adis discover`: the lab's drones and cameras on the network ([`adis_discover`]).

use adis_discover::{self as discover, range::AddrRange, registry, sweep};
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::process::ExitCode;

/// Options of `adis discover`.
#[derive(clap::Args, Debug)]
pub struct DiscoverArgs {
    /// The lab's registry of components (see docs/discovery.md). Without it every device found
    /// is unknown.
    #[arg(long)]
    registry: Option<PathBuf>,
    /// Addresses to sweep: CIDR (192.168.1.0/24) or A-B (192.168.1.10-60); repeatable.
    /// Default: the registry's `range`, else the /24 around each reserved address.
    #[arg(long)]
    range: Vec<String>,
    /// Seconds to wait for the answers (above 0, at most 60).
    #[arg(long, default_value = "2", value_parser = crate::cli::positive_seconds)]
    timeout: adis_common::units::Seconds,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Do not delete the ranges' entries from the ARP cache before probing (by default they
    /// are, as root, so that a device that left in the last minute is not reported online).
    #[arg(long)]
    keep_cache: bool,
    /// Do not probe: report what the ARP cache holds now.
    #[arg(long)]
    no_sweep: bool,
    /// The ARP table to read.
    #[arg(long, default_value = "/proc/net/arp", hide = true)]
    arp: PathBuf,
}

/// `adis discover`.
pub fn discover_cmd(a: &DiscoverArgs) -> Result<ExitCode> {
    anyhow::ensure!(
        a.timeout.get() <= 60.0,
        "--timeout must be a number of seconds in (0, 60], got {}",
        a.timeout.get()
    );
    let reg = match &a.registry {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read {}", p.display()))?;
            registry::parse(&text).with_context(|| format!("{}", p.display()))?
        }
        None => registry::Registry::default(),
    };
    let ranges: Vec<AddrRange> = if a.range.is_empty() {
        registry::default_ranges(&reg)
    } else {
        a.range
            .iter()
            .map(|r| r.parse::<AddrRange>().context("--range"))
            .collect::<Result<_>>()?
    };
    if ranges.is_empty() && !a.no_sweep {
        anyhow::bail!(
            "nothing to sweep: give --range, or a registry with a range or reserved addresses"
        );
    }
    let total: u32 = ranges.iter().map(AddrRange::len).sum();
    let entries = if a.no_sweep {
        sweep::read_arp(&a.arp)?
    } else {
        eprintln!(
            "discover: probing {total} addresses ({}), waiting {} s for answers",
            ranges
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", "),
            a.timeout.get()
        );
        let s = sweep::sweep(&ranges, a.timeout.duration(), &a.arp, a.keep_cache)?;
        if let sweep::Cleared::Failed(why) = &s.cleared {
            eprintln!(
                "discover: could not clear the cached entries ({why}; needs root): a device that left in the last minute may still show as online"
            );
        }
        if s.send_errors > 0 {
            eprintln!(
                "discover: {} probes refused by the kernel ({})",
                s.send_errors,
                s.last_error.as_deref().unwrap_or("")
            );
        }
        let answered = s
            .entries
            .iter()
            .filter(|e| e.is_resolved() && ranges.iter().any(|r| r.contains(e.address)))
            .count();
        eprintln!(
            "discover: {answered} devices answered, {} probes from {} sockets in {:.2} s{}",
            s.sent,
            s.sockets,
            s.elapsed.as_secs_f64(),
            match s.cleared {
                sweep::Cleared::Deleted(n) => format!(" ({n} cached entries cleared first)"),
                sweep::Cleared::Kept => " (cache kept)".to_string(),
                sweep::Cleared::Failed(_) => String::new(),
            }
        );
        s.entries
    };
    let report = discover::report(&reg, &entries, &ranges);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.to_text());
    }
    Ok(ExitCode::SUCCESS)
}
