//! The realistic profile's step responses against the model tum_ardrone identified from real
//! AR.Drone flights (J. Engel, J. Sturm, D. Cremers, IROS 2012; DroneKalmanFilter.cpp):
//! each channel is stepped on the simulated clock and its gain, rate and delay fitted from the
//! ground truth (and the navdata, for the sensor delays), within 10 %. The ideal profile's
//! figures are printed next to them (`cargo test -p adis-sim --test it -- dynamics --nocapture`).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_sim::physics::{
    Profile, TUM_DRAG_PER_S, TUM_SPEED_PER_TILT_M_S, TUM_TILT_RATE_PER_S, TUM_VZ_RATE_PER_S,
    TUM_YAW_RATE_PER_S,
};
use adis_sim::{SimDrone, SimParams, Truth};
use navdata::at::{AtCommand, Batch, Command, Pcmd, PcmdFlags, RefFlags, Sequencer};
use navdata::Navdata;

/// One physics step's truth and the navdata packet built at the same time.
struct Rec {
    truth: Truth,
    /// Navdata roll, rad (right side down +), and left speed, m/s; `None` between packets.
    nav: Option<(f64, f64)>,
    /// Navdata (ultrasound) altitude, mm.
    altitude_mm: Option<i32>,
}

/// Takes off, hovers, then sends `step` from `t0` (on the 5 ms grid) every 30 ms for `secs`;
/// one record per 5 ms from `t0 - 0.5 s`.
fn step_response(params: SimParams, step: Pcmd, secs: f64) -> (Vec<Rec>, f64) {
    let mut sim = SimDrone::new(params);
    let mut seq = Sequencer::new();
    let mut t_us = 0u64;
    let mut out = vec![0u8; 4096];
    let mut send = |sim: &mut SimDrone, t: u64, cmds: &[Command<'_>]| {
        let mut b = Batch::new();
        for c in cmds {
            b.push(&AtCommand {
                seq: seq.next(),
                command: *c,
            })
            .unwrap();
        }
        sim.on_at_datagram(t, b.as_bytes());
    };
    sim.on_navdata_wakeup(0);
    send(
        &mut sim,
        0,
        &[Command::Config {
            key: "general:navdata_demo",
            value: "FALSE",
        }],
    );
    let hover = Pcmd {
        flags: PcmdFlags::PROGRESSIVE,
        ..Pcmd::hover()
    };
    let t0_us = 8_000_000u64;
    let end_us = t0_us + (secs * 1e6) as u64;
    let mut recs = Vec::new();
    let mut next_cmd = 0u64;
    while t_us < end_us {
        if t_us >= next_cmd {
            let p = if t_us >= t0_us { step } else { hover };
            let r = if t_us < 500_000 {
                Command::Ref(RefFlags::LAND)
            } else {
                Command::Ref(RefFlags::TAKEOFF)
            };
            send(&mut sim, t_us, &[r, Command::Pcmd(p)]);
            next_cmd = if t_us < t0_us {
                (t_us + 30_000).min(t0_us)
            } else {
                t_us + 30_000
            };
        }
        t_us += 5_000;
        let mut nav = None;
        let mut altitude_mm = None;
        while let Some(n) = sim.poll_navdata(t_us, &mut out) {
            let p = Navdata::parse(&out[..n]).unwrap();
            if let Some(d) = p.demo() {
                nav = Some((
                    f64::from(d.phi_mdeg).to_radians() / 1000.0,
                    -f64::from(d.vy_mm_s) / 1000.0,
                ));
                altitude_mm = Some(d.altitude_mm);
            }
        }
        sim.advance(t_us);
        if t_us + 500_000 >= t0_us {
            recs.push(Rec {
                truth: sim.truth(),
                nav,
                altitude_mm,
            });
        }
    }
    (recs, t0_us as f64 * 1e-6)
}

/// A first-order-with-delay fit of `y(t)` stepped at `t0`: (gain, rate 1/s, delay s), from the
/// final value and the 5 % and 63.2 % crossings.
fn first_order(ts: &[f64], ys: &[f64], t0: f64, command: f64) -> (f64, f64, f64) {
    let i0 = ts.iter().position(|&t| t >= t0).unwrap();
    let y0 = ys[..i0].iter().rev().take(20).sum::<f64>() / 20.0;
    let yinf = ys.iter().rev().take(20).sum::<f64>() / 20.0;
    let cross = |x: f64| {
        let target = y0 + x * (yinf - y0);
        let up = yinf > y0;
        (i0..ts.len())
            .find(|&i| if up { ys[i] >= target } else { ys[i] <= target })
            .map(|i| {
                // Linear interpolation between the samples around the crossing.
                let (ta, tb, ya, yb) = (ts[i - 1], ts[i], ys[i - 1], ys[i]);
                ta + (target - ya) / (yb - ya) * (tb - ta)
            })
            .unwrap()
    };
    let (t5, t63) = (cross(0.05), cross(1.0 - (-1.0f64).exp()));
    let l5 = -(0.95f64).ln();
    let tau = (t63 - t5) / (1.0 - l5);
    let delay = t5 - tau * l5 - t0;
    ((yinf - y0) / command, 1.0 / tau, delay)
}

/// The lag (a multiple of 5 ms up to 150 ms) that best aligns `nav` with `truth`, ignoring a
/// constant offset (the velocity bias).
fn best_lag_s(truth: &[f64], nav: &[(usize, f64)]) -> f64 {
    (0..=30)
        .map(|lag| {
            let d: Vec<f64> = nav
                .iter()
                .filter(|(i, _)| *i >= lag)
                .map(|(i, v)| v - truth[i - lag])
                .collect();
            let m = d.iter().sum::<f64>() / d.len() as f64;
            let var = d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / d.len() as f64;
            (lag, var)
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(lag, _)| lag as f64 * 0.005)
        .unwrap()
}

/// Every identified quantity of one profile.
#[derive(Debug)]
struct Figures {
    tilt_gain_per_unit_rad: f64,
    tilt_rate_per_s: f64,
    command_delay_s: f64,
    drag_per_s: f64,
    speed_per_tilt_m_s: f64,
    vz_up_gain_m_s_per_unit: f64,
    vz_rate_per_s: f64,
    vz_down_gain_m_s_per_unit: f64,
    yaw_gain_rad_s_per_unit: f64,
    yaw_rate_per_s: f64,
    navdata_velocity_delay_s: f64,
    navdata_attitude_delay_s: f64,
}

fn identify(profile: Profile) -> Figures {
    let params = SimParams::of(profile);
    let pcmd = |roll: f32, gaz: f32, yaw: f32| Pcmd {
        flags: PcmdFlags::PROGRESSIVE,
        roll,
        pitch: 0.0,
        gaz,
        yaw,
    };
    // Roll: the attitude channel, then the horizontal speed it drives.
    // Noise-free sensors here, so the lag search sees only the delay (the noise has its test).
    let quiet = SimParams {
        velocity_sigma_m_s: 0.0,
        velocity_sigma_per_m: 0.0,
        attitude_sigma_rad: 0.0,
        ..params.clone()
    };
    let (recs, t0) = step_response(quiet, pcmd(0.5, 0.0, 0.0), 8.0);
    let ts: Vec<f64> = recs.iter().map(|r| r.truth.t_s).collect();
    let roll: Vec<f64> = recs.iter().map(|r| r.truth.roll_rad).collect();
    let (tilt_gain, tilt_rate, command_delay) = first_order(&ts, &roll, t0, 0.5);
    // dv/dt = c1 (c2 f - v), f = -sin(roll) cos(pitch) for the left speed at yaw 0: least
    // squares of dv/dt on (f, v) over the response.
    let (mut sff, mut sfv, mut svv, mut sfa, mut sva) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for w in recs.windows(2) {
        let (a, b) = (&w[0].truth, &w[1].truth);
        if a.t_s < t0 {
            continue;
        }
        let f = -a.roll_rad.sin() * a.pitch_rad.cos();
        let v = a.velocity_world_m_s[1];
        let acc = (b.velocity_world_m_s[1] - v) / (b.t_s - a.t_s);
        sff += f * f;
        sfv += f * v;
        svv += v * v;
        sfa += f * acc;
        sva += v * acc;
    }
    let det = sff * svv - sfv * sfv;
    let ka = (sfa * svv - sva * sfv) / det;
    let kv = (sff * sva - sfv * sfa) / det;
    let drag = -kv;
    // Sensor delays: the navdata's left speed and roll against the truth.
    let v_left: Vec<f64> = recs.iter().map(|r| r.truth.velocity_world_m_s[1]).collect();
    let nav_v: Vec<(usize, f64)> = recs
        .iter()
        .enumerate()
        .filter_map(|(i, r)| r.nav.map(|n| (i, n.1)))
        .collect();
    let nav_roll: Vec<(usize, f64)> = recs
        .iter()
        .enumerate()
        .filter_map(|(i, r)| r.nav.map(|n| (i, n.0)))
        .collect();
    // Vertical speed, up and down.
    let vz =
        |recs: &[Rec]| -> Vec<f64> { recs.iter().map(|r| r.truth.velocity_world_m_s[2]).collect() };
    let (up, t0u) = step_response(params.clone(), pcmd(0.0, 0.5, 0.0), 4.0);
    let tu: Vec<f64> = up.iter().map(|r| r.truth.t_s).collect();
    let (vz_up_gain, vz_rate, _) = first_order(&tu, &vz(&up), t0u, 0.5);
    let (down, t0d) = step_response(params.clone(), pcmd(0.0, -0.2, 0.0), 3.0);
    let td: Vec<f64> = down.iter().map(|r| r.truth.t_s).collect();
    let (vz_down_gain, _, _) = first_order(&td, &vz(&down), t0d, -0.2);
    // Yaw rate (PCMD yaw + spins right: yaw decreases).
    let (yr, t0y) = step_response(params, pcmd(0.0, 0.0, -0.5), 1.5);
    let ty: Vec<f64> = yr.iter().map(|r| r.truth.t_s).collect();
    let rate: Vec<f64> = yr
        .windows(2)
        .map(|w| {
            adis_sim::physics::wrap_pi(w[1].truth.yaw_rad - w[0].truth.yaw_rad)
                / (w[1].truth.t_s - w[0].truth.t_s)
        })
        .collect();
    let (yaw_gain, yaw_rate, _) = first_order(&ty[1..], &rate, t0y, 0.5);
    Figures {
        tilt_gain_per_unit_rad: tilt_gain,
        tilt_rate_per_s: tilt_rate,
        command_delay_s: command_delay,
        drag_per_s: drag,
        speed_per_tilt_m_s: ka / drag,
        vz_up_gain_m_s_per_unit: vz_up_gain,
        vz_rate_per_s: vz_rate,
        vz_down_gain_m_s_per_unit: vz_down_gain,
        yaw_gain_rad_s_per_unit: yaw_gain,
        yaw_rate_per_s: yaw_rate,
        navdata_velocity_delay_s: best_lag_s(&v_left, &nav_v),
        navdata_attitude_delay_s: best_lag_s(&roll, &nav_roll),
    }
}

fn within(name: &str, got: f64, want: f64, tol: f64) {
    assert!(
        (got - want).abs() <= tol,
        "{name}: {got:.4}, the identified model has {want:.4} (tolerance {tol:.4})"
    );
}

#[test]
fn realistic_step_responses_match_the_identified_model_within_10_percent() {
    let ideal = identify(Profile::Ideal);
    eprintln!("ideal:     {ideal:?}");
    let f = identify(Profile::Realistic);
    eprintln!("realistic: {f:?}");
    // The firmware's mapping: a unit PCMD is control:euler_angle_max, control_vz_max,
    // control_yaw (the fixture's defaults: 0.2094 rad, 0.7 m/s, 1.745 rad/s).
    let ten = |x: f64| 0.1 * x;
    within(
        "tilt gain, rad/unit",
        f.tilt_gain_per_unit_rad,
        0.2094,
        ten(0.2094),
    );
    within(
        "tilt rate (c3), 1/s",
        f.tilt_rate_per_s,
        TUM_TILT_RATE_PER_S,
        ten(10.0),
    );
    within("command delay, s", f.command_delay_s, 0.050, ten(0.050));
    within(
        "horizontal drag (c1), 1/s",
        f.drag_per_s,
        TUM_DRAG_PER_S,
        ten(0.58),
    );
    within(
        "speed per unit tilt (c2), m/s",
        f.speed_per_tilt_m_s,
        TUM_SPEED_PER_TILT_M_S,
        ten(17.8),
    );
    within(
        "vz gain up, m/s/unit",
        f.vz_up_gain_m_s_per_unit,
        0.7,
        ten(0.7),
    );
    within(
        "vz rate (c7), 1/s",
        f.vz_rate_per_s,
        TUM_VZ_RATE_PER_S,
        ten(1.4),
    );
    within(
        "vz gain down, m/s/unit",
        f.vz_down_gain_m_s_per_unit,
        1.4,
        ten(1.4),
    );
    within(
        "yaw gain, rad/s/unit",
        f.yaw_gain_rad_s_per_unit,
        1.7453,
        ten(1.7453),
    );
    within(
        "yaw rate (c5), 1/s",
        f.yaw_rate_per_s,
        TUM_YAW_RATE_PER_S,
        ten(10.0),
    );
    within(
        "navdata xyz delay, s",
        f.navdata_velocity_delay_s,
        0.040,
        ten(0.040),
    );
    within(
        "navdata rpy delay, s",
        f.navdata_attitude_delay_s,
        0.0,
        0.005,
    );
}

#[test]
fn realistic_sensors_flow_noise_grows_with_height_and_the_ultrasound_updates_at_25_hz() {
    let p = SimParams::realistic();
    let climb = Pcmd {
        flags: PcmdFlags::PROGRESSIVE,
        gaz: 0.5,
        ..Pcmd::hover()
    };
    let (recs, _) = step_response(p.clone(), climb, 4.0);
    // The navdata's left speed against the truth 40 ms before (its delay), by height band.
    let lag = (p.navdata_xyz_delay_us / 5_000) as usize;
    let sigma_in = |lo: f64, hi: f64| {
        let d: Vec<f64> = (lag..recs.len())
            .filter(|&i| (lo..hi).contains(&recs[i - lag].truth.position_world_m[2]))
            .filter_map(|i| {
                let r = &recs[i];
                r.nav
                    .map(|n| n.1 - recs[i - lag].truth.velocity_world_m_s[1])
            })
            .collect();
        assert!(d.len() > 100, "{} samples in {lo}-{hi} m", d.len());
        let m = d.iter().sum::<f64>() / d.len() as f64;
        (d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / d.len() as f64).sqrt()
    };
    let model = |h: f64| p.velocity_sigma_m_s + p.velocity_sigma_per_m * h;
    let (low, high) = (sigma_in(0.9, 1.3), sigma_in(2.0, 2.4));
    eprintln!("flow noise: {low:.4} m/s at 0.9-1.3 m, {high:.4} m/s at 2.0-2.4 m");
    within("flow noise at 1.1 m", low, model(1.1), 0.15 * model(1.1));
    within("flow noise at 2.2 m", high, model(2.2), 0.15 * model(2.2));
    assert!(high > 1.3 * low);
    // Ultrasound: a new reading every 40 ms while the 200 Hz navdata repeats it.
    let alts: Vec<i32> = recs
        .iter()
        .rev()
        .take(400)
        .filter_map(|r| r.altitude_mm)
        .collect();
    let changes = alts.windows(2).filter(|w| w[0] != w[1]).count();
    // Runs of one reading: 8 packets (40 ms) each; two noisy readings can round alike.
    let mut runs = [0usize; 32];
    let mut run = 1;
    for w in alts.windows(2) {
        if w[0] == w[1] {
            run += 1;
        } else {
            runs[run.min(31)] += 1;
            run = 1;
        }
    }
    let mode = (0..32).max_by_key(|&k| runs[k]).unwrap();
    eprintln!("ultrasound: {changes} new readings in 2 s of 200 Hz navdata, runs {runs:?}");
    assert_eq!(mode, 8, "runs of one ultrasound reading: {runs:?}");
    assert!((44..=51).contains(&changes), "{changes} readings in 2 s");
}

proptest::proptest! {
    /// `--profile`'s parser: a known name round-trips, anything else is a clear error.
    #[test]
    fn profile_names_parse_or_are_refused(s in "(?i)(ideal|realistic)|\\PC{0,12}") {
        match s.parse::<Profile>() {
            Ok(p) => proptest::prop_assert_eq!(p.name(), s.as_str()),
            Err(e) => proptest::prop_assert!(e.contains("realistic or ideal")),
        }
        proptest::prop_assert_eq!("ideal".parse::<Profile>(), Ok(Profile::Ideal));
        proptest::prop_assert_eq!("realistic".parse::<Profile>(), Ok(Profile::Realistic));
    }
}

#[test]
fn realistic_battery_lasts_about_12_minutes_of_hover_and_drains_faster_under_load() {
    let p = SimParams::realistic();
    let hold = Pcmd {
        flags: PcmdFlags::PROGRESSIVE,
        ..Pcmd::hover()
    };
    let climb = Pcmd { gaz: 1.0, ..hold };
    let drain_per_s = |step: Pcmd| {
        let (recs, t0) = step_response(p.clone(), step, 1.5);
        let a = recs.iter().find(|r| r.truth.t_s >= t0 + 0.5).unwrap().truth;
        let b = recs.last().unwrap().truth;
        (a.battery_percent - b.battery_percent) / (b.t_s - a.t_s)
    };
    let hover = drain_per_s(hold);
    // ~12 min of flight from a full pack (shared/reference/ardrone-protocol.md).
    let life_s = 100.0 / hover;
    eprintln!("battery: {life_s:.0} s of hover from full");
    within("hover battery life, s", life_s, 720.0, 36.0);
    // Climbing at 0.7 m/s needs more thrust than hovering (the vertical drag): more drain.
    let load = drain_per_s(climb);
    eprintln!(
        "battery: a full climb drains {:.3} times the hover rate",
        load / hover
    );
    assert!(load > hover * 1.02, "climb {load} vs hover {hover} %/s");
}
