//! The house rules of docs/architecture.md, checked on the workspace's own manifests: every
//! member is in the crate table, dependency arrows only point down the table, and the
//! firmware side (adis-common, navdata, drone-fw, adis-controllers) depends on no host crate,
//! not even for its tests.

use serde_json::Value;
use std::collections::BTreeMap;

/// The workspace's packages: name -> (normal dependencies, dev-dependencies), workspace only.
fn members() -> BTreeMap<String, (Vec<String>, Vec<String>)> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args([
            "metadata",
            "--no-deps",
            "--offline",
            "--format-version",
            "1",
        ])
        .current_dir(adis_tests::common::repo_root())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m: Value = serde_json::from_slice(&out.stdout).unwrap();
    let pkgs = m["packages"].as_array().unwrap();
    let names: Vec<String> = pkgs
        .iter()
        .map(|p| p["name"].as_str().unwrap().to_string())
        .collect();
    pkgs.iter()
        .map(|p| {
            let deps = |kind: Option<&str>| {
                p["dependencies"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .filter(|d| d["kind"].as_str() == kind)
                    .map(|d| d["name"].as_str().unwrap().to_string())
                    .filter(|n| names.contains(n))
                    .collect::<Vec<_>>()
            };
            (
                p["name"].as_str().unwrap().to_string(),
                (deps(None), deps(Some("dev"))),
            )
        })
        .collect()
}

/// The crate column of docs/architecture.md's table, in order.
fn table() -> Vec<String> {
    let doc = std::fs::read_to_string(adis_tests::common::repo_root().join("docs/architecture.md"))
        .unwrap();
    doc.lines()
        .filter(|l| {
            l.starts_with("| ")
                && l.split('|')
                    .nth(1)
                    .is_some_and(|c| c.trim().parse::<u32>().is_ok())
        })
        .map(|l| {
            l.split('|')
                .nth(2)
                .unwrap()
                .trim()
                .trim_matches('`')
                .to_string()
        })
        .collect()
}

/// The rule, on any (members, order): a crate's normal dependencies come before it.
fn upward_arrows(
    members: &BTreeMap<String, (Vec<String>, Vec<String>)>,
    order: &[String],
) -> Vec<String> {
    let rank = |n: &str| order.iter().position(|o| o == n);
    let mut bad = Vec::new();
    for (name, (deps, _)) in members {
        for d in deps {
            if rank(d) >= rank(name) {
                bad.push(format!("{name} -> {d}"));
            }
        }
    }
    bad
}

#[test]
fn every_crate_is_in_the_table_and_arrows_point_down() {
    let members = members();
    let order = table();
    let mut listed = order.clone();
    listed.sort();
    let mut names: Vec<String> = members.keys().cloned().collect();
    names.sort();
    assert_eq!(
        listed, names,
        "docs/architecture.md's table vs the workspace"
    );
    assert_eq!(upward_arrows(&members, &order), Vec::<String>::new());
    // The check bites: the same table upside down has arrows pointing up.
    let reversed: Vec<String> = order.iter().rev().cloned().collect();
    assert!(upward_arrows(&members, &reversed).contains(&"drone-fw -> navdata".to_string()));
}

#[test]
fn the_firmware_side_depends_on_no_host_crate() {
    let members = members();
    let firmware = ["adis-common", "navdata", "drone-fw", "adis-controllers"];
    for f in firmware {
        let (deps, dev) = &members[f];
        for d in deps.iter().chain(dev) {
            assert!(
                firmware.contains(&d.as_str()),
                "{f} depends on the host crate {d}"
            );
        }
    }
}

/// The link's freshness reads no calendar (docs/protocol/link.md, "Sessions"): no file of the
/// link, its endpoints or the programs' link glue names `SystemTime`, so no date (2028, when
/// link v1's wall-clock sequence numbers wrapped, or any other) changes what is accepted.
#[test]
fn the_link_reads_no_calendar() {
    let root = adis_tests::common::repo_root();
    let files = [
        "navdata/src/link.rs",
        "navdata/src/link/session.rs",
        "navdata/src/reliable.rs",
        "drone-fw/src/runtime/mod.rs",
        "host-sdk/adis/src/link_io.rs",
        "host-sdk/adis/src/server.rs",
        "host-sdk/adis/src/command.rs",
        "host-sdk/adis/src/camnode.rs",
        "host-sdk/adis/src/viz/mod.rs",
        "host-sdk/adis/src/vlab.rs",
        "host-sdk/adis/src/cli/record.rs",
        "host-sdk/localize/src/server_core.rs",
        "host-sdk/sim/src/net.rs",
    ];
    for f in files {
        let text = std::fs::read_to_string(root.join(f)).unwrap();
        assert!(!text.contains("SystemTime"), "{f} reads the calendar");
    }
}
