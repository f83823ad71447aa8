//! `adis sim --netns`: one network namespace per simulated drone, each reached through a veth
//! pair, so a client that binds the drone's port numbers locally (PyPI `ardrone` binds
//! ('', 5554)) runs unchanged on this machine.
//!
//! Drone k runs as a child `ip netns exec PREFIXk adis sim --drones 1 --ip 0.0.0.0 ...` (no
//! unsafe code: the child enters the namespace, not a thread of ours). Its link is the /30
//! NET + 4k: the host side of the veth pair is NET + 4k + 1, the drone (inside, `eth0`) is
//! NET + 4k + 2, and the namespace's loopback also carries 192.168.1.1, the address a drone has
//! on its own network. The namespaces (and with them the veth pairs) are deleted on exit, on
//! Ctrl-C and SIGTERM, and on any error after they were made.

use super::SimArgs;
use anyhow::{bail, Context, Result};
use std::net::Ipv4Addr;
use std::process::{Child, Command, ExitCode, Stdio};

/// One drone's link.
#[derive(Debug, Clone)]
struct Link {
    ns: String,
    host_if: String,
    drone_if: String,
    host_ip: Ipv4Addr,
    drone_ip: Ipv4Addr,
}

fn links(a: &SimArgs) -> Result<Vec<Link>> {
    // Interface names hold 15 bytes: the prefix's alphanumerics, as many as fit with k and
    // the side letter.
    let digits = a.drones.saturating_sub(1).max(1).ilog10() as usize + 1;
    let tag: String = a
        .netns_prefix
        .chars()
        .filter(char::is_ascii_alphanumeric)
        .take(14 - digits)
        .collect();
    let base = u32::from(a.netns_net);
    anyhow::ensure!(
        base % 4 == 0,
        "--netns-net must be a multiple of 4 (a /30 boundary)"
    );
    (0..a.drones)
        .map(|k| {
            let net = base
                .checked_add(4 * u32::from(k))
                .context("--netns-net + 4 x --drones overflows")?;
            Ok(Link {
                ns: format!("{}{k}", a.netns_prefix),
                host_if: format!("{tag}{k}h"),
                drone_if: format!("{tag}{k}d"),
                host_ip: Ipv4Addr::from(net + 1),
                drone_ip: Ipv4Addr::from(net + 2),
            })
        })
        .collect()
}

fn ip(args: &[&str]) -> Result<()> {
    let out = Command::new("ip")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .with_context(|| format!("running ip {}", args.join(" ")))?;
    if !out.status.success() {
        bail!(
            "ip {} failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}

/// Whether this process runs as root (effective uid 0, from /proc: no unsafe code).
fn is_root() -> bool {
    std::fs::read_to_string("/proc/self/status").is_ok_and(|s| {
        s.lines()
            .find_map(|l| l.strip_prefix("Uid:"))
            .and_then(|l| l.split_whitespace().nth(1))
            == Some("0")
    })
}

/// Owns the namespaces and children: dropping it kills the children and deletes the
/// namespaces (the veth pairs go with them).
#[derive(Default)]
struct Guard {
    namespaces: Vec<String>,
    host_ifs: Vec<String>,
    children: Vec<Child>,
}

impl Drop for Guard {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        // The kernel deletes a namespace's devices asynchronously: delete the host sides now.
        for h in &self.host_ifs {
            let _ = ip(&["link", "del", h]);
        }
        for ns in self.namespaces.iter().rev() {
            if let Err(e) = ip(&["netns", "del", ns]) {
                eprintln!("cleaning up: {e:#}");
            } else {
                eprintln!("namespace {ns} deleted");
            }
        }
    }
}

fn set_up(l: &Link, g: &mut Guard) -> Result<()> {
    ip(&["netns", "add", &l.ns]).with_context(|| format!("creating namespace {}", l.ns))?;
    g.namespaces.push(l.ns.clone());
    let host = format!("{}/30", l.host_ip);
    let drone = format!("{}/30", l.drone_ip);
    ip(&[
        "link",
        "add",
        &l.host_if,
        "type",
        "veth",
        "peer",
        "name",
        &l.drone_if,
    ])?;
    g.host_ifs.push(l.host_if.clone());
    ip(&["link", "set", &l.drone_if, "netns", &l.ns])?;
    let inside = |args: &[&str]| {
        let mut v = vec!["-n", l.ns.as_str()];
        v.extend_from_slice(args);
        ip(&v)
    };
    inside(&["link", "set", &l.drone_if, "name", "eth0"])?;
    inside(&["addr", "add", &drone, "dev", "eth0"])?;
    inside(&["link", "set", "eth0", "up"])?;
    inside(&["link", "set", "lo", "up"])?;
    inside(&["addr", "add", "192.168.1.1/32", "dev", "lo"])?;
    ip(&["addr", "add", &host, "dev", &l.host_if])?;
    ip(&["link", "set", &l.host_if, "up"])?;
    Ok(())
}

fn child_args(a: &SimArgs, k: u16) -> Vec<String> {
    let mut v: Vec<String> = vec![
        "sim".into(),
        "--drones".into(),
        "1".into(),
        "--ip".into(),
        "0.0.0.0".into(),
        "--first-index".into(),
        (a.first_index + k).to_string(),
        "--port-offset".into(),
        a.port_offset.to_string(),
        "--seed".into(),
        a.seed.to_string(),
        "--speed".into(),
        a.speed.get().to_string(),
        "--battery".into(),
        a.battery.to_string(),
        "--profile".into(),
        a.profile.name().into(),
        "--gusts".into(),
        a.gusts.to_string(),
        "--spacing".into(),
        a.spacing.to_string(),
        "--status-every".into(),
        a.status_every.get().to_string(),
    ];
    for (flag, p) in [("--telnet-port", a.telnet_port), ("--ftp-port", a.ftp_port)] {
        if let Some(p) = p {
            v.push(flag.into());
            v.push(p.to_string());
        }
    }
    if let Some((x, y)) = a.wind {
        v.push(format!("--wind={x},{y}"));
    }
    if let Some(d) = a.duration {
        v.push("--duration".into());
        v.push(d.get().to_string());
    }
    v
}

pub fn run(a: &SimArgs) -> Result<ExitCode> {
    anyhow::ensure!(
        a.mocap_to.is_empty(),
        "--netns does not take --mocap-to (run the simulated cameras without --netns)"
    );
    anyhow::ensure!(
        !a.same_ip,
        "--netns gives every drone its own address: drop --same-ip"
    );
    if !is_root() {
        bail!("--netns needs root (it creates network namespaces and veth pairs)");
    }
    if Command::new("ip")
        .arg("-V")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map_or(true, |s| !s.success())
    {
        bail!("--netns needs the `ip` command (iproute2) on PATH");
    }
    let links = links(a)?;
    for l in &links {
        anyhow::ensure!(
            l.host_if.len() <= 15,
            "interface name {} is too long: use a shorter --netns-prefix",
            l.host_if
        );
        if std::path::Path::new("/run/netns").join(&l.ns).exists() {
            bail!(
                "namespace {} already exists (another `adis sim --netns`? remove it with `ip netns del {}`)",
                l.ns,
                l.ns
            );
        }
    }
    let exe = std::env::current_exe().context("finding the adis executable")?;
    let exe = exe
        .to_str()
        .context("the adis executable's path is not UTF-8")?;
    let mut guard = Guard::default();
    for (k, l) in (0u16..).zip(&links) {
        set_up(l, &mut guard)?;
        let args = child_args(a, k);
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", &l.ns, exe]).args(&args);
        guard.children.push(
            cmd.spawn()
                .with_context(|| format!("starting drone {k} in {}", l.ns))?,
        );
        eprintln!(
            "drone {k}: namespace {}, reach it at {} (host side {} on {}; 192.168.1.1 inside)",
            l.ns, l.drone_ip, l.host_ip, l.host_if
        );
    }
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let code = rt.block_on(async {
        let mut term =
            tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        let mut tick = tokio::time::interval(std::time::Duration::from_millis(100));
        loop {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => { eprintln!("interrupted"); return Ok::<_, anyhow::Error>(0u8); }
                _ = term.recv() => { eprintln!("terminated"); return Ok(0); }
                _ = tick.tick() => {}
            }
            let mut all_done = true;
            for (k, c) in guard.children.iter_mut().enumerate() {
                match c.try_wait()? {
                    Some(s) if !s.success() => {
                        eprintln!("drone {k}'s simulator exited: {s}");
                        return Ok(1);
                    }
                    Some(_) => {}
                    None => all_done = false,
                }
            }
            if all_done {
                return Ok(0);
            }
        }
    })?;
    drop(guard);
    Ok(ExitCode::from(code))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::indexing_slicing)]
    use super::*;
    use clap::Parser;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        sim: SimArgs,
    }

    fn args(a: &[&str]) -> SimArgs {
        Cli::try_parse_from(std::iter::once("sim").chain(a.iter().copied()))
            .unwrap()
            .sim
    }

    #[test]
    fn drone_k_gets_its_own_slash_30_and_short_distinct_interface_names() {
        let a = args(&[
            "--netns",
            "--drones",
            "12",
            "--netns-prefix",
            "wtsim-a-very-long-prefix-",
        ]);
        let l = links(&a).unwrap();
        assert_eq!(l[0].ns, "wtsim-a-very-long-prefix-0");
        assert_eq!(l[0].host_ip, Ipv4Addr::new(10, 213, 0, 1));
        assert_eq!(l[0].drone_ip, Ipv4Addr::new(10, 213, 0, 2));
        assert_eq!(l[11].host_ip, Ipv4Addr::new(10, 213, 0, 45));
        assert_eq!(l[11].drone_ip, Ipv4Addr::new(10, 213, 0, 46));
        let mut names: Vec<&str> = l.iter().flat_map(|x| [&*x.host_if, &*x.drone_if]).collect();
        assert!(names.iter().all(|n| n.len() <= 15), "{names:?}");
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), 24);
        let bad = args(&["--netns", "--netns-net", "10.213.0.2"]);
        assert!(links(&bad).is_err());
    }

    #[test]
    fn the_children_get_one_drone_each_with_its_index() {
        let a = args(&[
            "--netns",
            "--drones",
            "3",
            "--wind",
            "1,-2",
            "--duration",
            "5",
        ]);
        let c = child_args(&a, 2);
        let v: Vec<&str> = c.iter().map(String::as_str).collect();
        assert!(v.windows(2).any(|w| w == ["--drones", "1"]));
        assert!(v.windows(2).any(|w| w == ["--ip", "0.0.0.0"]));
        assert!(v.windows(2).any(|w| w == ["--first-index", "2"]));
        assert!(v.contains(&"--wind=1,-2"));
        assert!(v.windows(2).any(|w| w == ["--duration", "5"]));
        assert!(!v.contains(&"--netns"));
        // What the child gets parses.
        Cli::try_parse_from(std::iter::once("x").chain(v[1..].iter().copied())).unwrap();
    }
}
