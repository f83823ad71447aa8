//! Onboard vs host control, side by side in one run: the same hover controller flies
//! simulated drones at once, in real time, with the same simulated ceiling camera (1 cm noise,
//! 33 ms latency, 10 % loss):
//!
//! 1. onboard: `adis-fw` next to the drone (the loopback of the drone's own Linux), its tick
//!    locked to the fixes (the default: a fresh fix runs its tick), locked but waiting for its
//!    slot (`fix_early_tick = false`), and on a fixed grid (`fix_phase_lock = false`); the
//!    fixes straight from the camera, or over lab Wi-Fi (`lab::Wifi::LAB` between the camera
//!    and the firmware, as from the host's server);
//! 2. host over lab Wi-Fi: `adis fly` with 10-20 ms each way and 5 % loss between it and the
//!    drone (`lab::Wifi::LAB`);
//! 3. host over bad Wi-Fi: `adis fly` with the link of `FLY_DELAY_MS` (default 20) plus
//!    `FLY_JITTER_MS` (20) each way and `FLY_LOSS` (0.2) each way.
//!
//! For each: the hover error over `HOVER_S` seconds (default 30) from the simulator's ground
//! truth, a figure-8's error (`FIGURE8_S`, 24), and the fix-to-command latency from `PROBES`
//! probes (default 40): a fix offset by 2 m leaves the camera (or the link), and the time until
//! the AT*PCMD answering it (a saturated tilt) reaches the drone is measured, so it includes
//! the tick phase, the firmware and the Wi-Fi path to the drone. Beside it, the firmware's own
//! count over the whole flight (console `status`: each fix's arrival to the tick that used it).
//! Not a timed test: it prints figures (`bash bench/fly.sh`, docs/benchmarks.md).
//!
//! Needs the release `adis-fw` next to the `adis` binary (bench/fly.sh builds both), or its
//! path in `ADIS_FW`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_tests::lab;

use adis_sim::SimParams;
use lab::{Lab, Wifi};
use std::time::Duration;

fn env_f64(name: &str, default: f64) -> f64 {
    match std::env::var(name) {
        Ok(v) => match v.parse::<f64>() {
            Ok(x) if x.is_finite() && x >= 0.0 => x,
            _ => {
                eprintln!("{name}={v:?} is not a non-negative number");
                std::process::exit(2);
            }
        },
        Err(_) => default,
    }
}

struct Figures {
    label: String,
    rms_m: f64,
    max_m: f64,
    samples: usize,
    /// Figure-8 (12 s period, 0.5 m half-width): samples farther than 15 cm from the curve,
    /// and the RMS distance to it.
    f8_far: f64,
    f8_rms_m: f64,
    latencies_ms: Vec<f64>,
    probes: usize,
    /// The firmware's own count over the whole flight (console `status`): a fix's arrival to
    /// the tick that used it, p50 and p95 in ms, and the fixes counted.
    onboard_wait: Option<(f64, f64, u64)>,
}

/// "fix to tick p50 A us p95 B us (N fixes)" in the console's `status`.
fn onboard_wait(status: &str) -> Option<(f64, f64, u64)> {
    let rest = status.split("fix to tick p50 ").nth(1)?;
    let mut w = rest.split_whitespace();
    let p50: f64 = w.next()?.parse().ok()?;
    let p95: f64 = w.nth(2)?.parse().ok()?;
    let n: u64 = w.nth(1)?.trim_start_matches('(').parse().ok()?;
    Some((p50 / 1e3, p95 / 1e3, n))
}

fn pct(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Distance from `p` to the figure-8 around `c` (12 s period), metres.
fn figure8_distance(c: [f32; 2], p: [f64; 3]) -> f64 {
    (0..2000)
        .map(|i| {
            let (r, _, _) = adis_common::trajectory::figure8(c, 12.0, i as f32 * 12.0 / 2000.0);
            (f64::from(r[0]) - p[0]).hypot(f64::from(r[1]) - p[1])
        })
        .fold(f64::INFINITY, f64::min)
}

struct Run {
    n: u8,
    command: Vec<String>,
    wifi: Wifi,
    /// Added to the firmware's configuration.
    extra: &'static str,
    /// Added to the label.
    note: &'static str,
    /// Between the camera and the firmware.
    fix_link: Wifi,
}

fn fly(run: Run, hover_s: f64, probes: usize, f8_s: f64) -> Figures {
    let Run {
        n,
        command,
        wifi,
        extra,
        note,
        fix_link,
    } = run;
    let cmd: Vec<&str> = command.iter().map(String::as_str).collect();
    let params = SimParams {
        // The same drone in each run (the seed sets its sensor biases): only the link differs.
        start_position_world_m: [0.4, 0.3],
        ..SimParams::default()
    };
    let mut lab = if fix_link == Wifi::NONE {
        Lab::start_wifi(n, params, extra, &cmd, wifi)
    } else {
        Lab::start_fix_link(n, params, extra, &cmd, fix_link)
    };
    let sp = [0.0, 0.0, 1.0];
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    std::thread::sleep(Duration::from_secs(6));
    let samples = lab.record(hover_s);
    let rms_m = lab::rms(&samples, sp);
    let max_m = samples
        .iter()
        .map(|p| ((p[0] - sp[0]).powi(2) + (p[1] - sp[1]).powi(2)).sqrt())
        .fold(0.0, f64::max);
    let mut latencies_ms = Vec::new();
    for _ in 0..probes {
        if let Some(d) = lab.probe_latency() {
            latencies_ms.push(d.as_secs_f64() * 1e3);
        }
        // Let the hover settle after the kick of the probe's two saturated ticks.
        std::thread::sleep(Duration::from_millis(900));
    }
    latencies_ms.sort_by(f64::total_cmp);
    // The figure-8 around the hover point, after half a lap to settle.
    lab.act_ok(navdata::link::Action::StartController {
        name: "figure8".try_into().unwrap(),
    });
    std::thread::sleep(Duration::from_secs(6));
    let f8 = lab.record(f8_s);
    let d: Vec<f64> = f8
        .iter()
        .map(|p| figure8_distance([0.0, 0.0], *p))
        .collect();
    let f8_far = d.iter().filter(|x| **x > 0.15).count() as f64 / d.len().max(1) as f64;
    let f8_rms_m = (d.iter().map(|x| x * x).sum::<f64>() / d.len().max(1) as f64).sqrt();
    let label = format!("{}{note}", lab.label);
    let onboard_wait = onboard_wait(&lab.console("status"));
    lab.act_ok(navdata::link::Action::Land);
    lab.stop();
    Figures {
        label,
        rms_m,
        max_m,
        samples: samples.len(),
        f8_far,
        f8_rms_m,
        latencies_ms,
        probes,
        onboard_wait,
    }
}

fn main() {
    // `cargo bench` passes --bench; nothing else is taken.
    let adis = adis_tests::common::adis_bin().to_string();
    let fw = std::env::var("ADIS_FW").unwrap_or_else(|_| {
        std::path::Path::new(&adis)
            .with_file_name("adis-fw")
            .display()
            .to_string()
    });
    if !std::path::Path::new(&fw).is_file() {
        eprintln!(
            "{fw} missing: cargo build --release -p drone-fw (bench/fly.sh does), or set ADIS_FW"
        );
        std::process::exit(2);
    }
    let hover_s = env_f64("HOVER_S", 30.0);
    let probes = env_f64("PROBES", 40.0) as usize;
    let bad = Wifi {
        delay_ms: env_f64("FLY_DELAY_MS", 20.0),
        jitter_ms: env_f64("FLY_JITTER_MS", 20.0),
        loss: env_f64("FLY_LOSS", 0.2).min(0.95),
    };
    let f8_s = env_f64("FIGURE8_S", 24.0);
    let run = |n, command: Vec<String>, wifi, extra, note| Run {
        n,
        command,
        wifi,
        extra,
        note,
        fix_link: Wifi::NONE,
    };
    let runs = [
        run(111u8, vec![fw.clone()], Wifi::NONE, "", ""),
        // The loop as it was: the 30 Hz grid on its own, a fix waits for the next tick.
        run(
            114,
            vec![fw.clone()],
            Wifi::NONE,
            "[failsafe]\nfix_phase_lock = false\n",
            ", tick on a fixed grid",
        ),
        // The lock without the early tick: the tick waits for its slot.
        run(
            115,
            vec![fw.clone()],
            Wifi::NONE,
            "[failsafe]\nfix_early_tick = false\n",
            ", locked tick waiting for its slot",
        ),
        // Onboard, the fixes come from the host's server over the lab's Wi-Fi.
        Run {
            fix_link: Wifi::LAB,
            ..run(
                116,
                vec![fw.clone()],
                Wifi::NONE,
                "",
                ", fixes over lab Wi-Fi (10-20 ms, 5 % loss)",
            )
        },
        Run {
            fix_link: Wifi::LAB,
            ..run(
                117,
                vec![fw.clone()],
                Wifi::NONE,
                "[failsafe]\nfix_early_tick = false\n",
                ", fixes over lab Wi-Fi, locked tick waiting for its slot",
            )
        },
        run(112, vec![adis.clone(), "fly".into()], Wifi::LAB, "", ""),
        run(113, vec![adis.clone(), "fly".into()], bad, "", ""),
    ];
    eprintln!(
        "flying {} drones side by side: {hover_s} s of hover, {probes} latency probes, {f8_s} s of figure-8 each",
        runs.len()
    );
    let handles: Vec<_> = runs
        .into_iter()
        .map(|r| std::thread::spawn(move || fly(r, hover_s, probes, f8_s)))
        .collect();
    // A run that fails (its panic message is above) is a row that says so; the others stand.
    let figures: Vec<Option<Figures>> = handles.into_iter().map(|h| h.join().ok()).collect();
    println!(
        "\n| | hover RMS ({hover_s:.0} s) | worst horizontal error | figure-8 beyond 15 cm | figure-8 RMS to the curve | fix-to-command min | p50 | mean | p95 | max | probes answered | firmware's own fix to tick p50 / p95 (fixes) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (i, f) in figures.iter().enumerate() {
        let Some(f) = f else {
            println!(
                "| run {} | did not fly (see its error above) | | | | | | | | | | |",
                i + 1
            );
            continue;
        };
        let l = &f.latencies_ms;
        println!(
            "| {} | {:.1} cm ({} samples) | {:.1} cm | {:.1} % | {:.1} cm | {:.1} ms | {:.1} ms | {:.1} ms | {:.1} ms | {:.1} ms | {} of {} | {} |",
            f.label,
            f.rms_m * 100.0,
            f.samples,
            f.max_m * 100.0,
            f.f8_far * 100.0,
            f.f8_rms_m * 100.0,
            pct(l, 0.0),
            pct(l, 0.5),
            l.iter().sum::<f64>() / l.len().max(1) as f64,
            pct(l, 0.95),
            l.last().copied().unwrap_or(f64::NAN),
            l.len(),
            f.probes,
            f.onboard_wait.map_or("-".to_string(), |(p50, p95, n)| format!(
                "{p50:.2} / {p95:.2} ms ({n})"
            )),
        );
    }
}
