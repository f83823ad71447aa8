//! The README's controller and its test ("Writing a controller") are the code the repository
//! compiles and runs: its first Rust block is byte for byte examples/toward.rs (a module of
//! the adis-controllers crate, where the README says to put a controller), its second
//! examples/tests/it/toward.rs (a test of this binary). And the law is damped.
use adis_controllers::Toward;
use drone_fw::controller::*;
use drone_fw::testing::{Harness, Seconds};

/// The fenced blocks of `lang` in the README's section `heading`.
fn readme_blocks(heading: &str, lang: &str) -> Vec<String> {
    let readme = include_str!("../../../README.md");
    let start = readme.find(heading).expect("the section");
    let section = &readme[start + heading.len()..];
    let section = &section[..section.find("\n## ").unwrap_or(section.len())];
    let mut blocks = Vec::new();
    let mut rest = section;
    let open = format!("```{lang}\n");
    while let Some(i) = rest.find(&open) {
        let body = &rest[i + open.len()..];
        let end = body.find("```\n").expect("a closed block");
        blocks.push(body[..end].to_string());
        rest = &body[end..];
    }
    blocks
}

#[test]
fn the_readme_controller_and_test_are_the_repositorys() {
    let blocks = readme_blocks("## Writing a controller\n", "rust");
    assert_eq!(blocks.len(), 2, "the controller and its test");
    assert_eq!(
        blocks[0],
        include_str!("../../toward.rs"),
        "README's controller block != examples/toward.rs: edit both"
    );
    assert_eq!(
        blocks[1],
        include_str!("toward.rs"),
        "README's test block != examples/tests/it/toward.rs: edit both"
    );
    let r = adis_controllers::registry();
    assert!(
        r.list().any(|(n, _)| n == "toward"),
        "registered as the README says"
    );
    assert!(r.create("toward").is_some_and(|c| c.name() == "toward"));
}

/// The README's first law: a = k e, undamped (the drone's drag damps it a little).
#[derive(Debug, Default)]
struct Proportional;

impl Controller for Proportional {
    fn name(&self) -> &'static str {
        "proportional"
    }
    fn update(
        &mut self,
        _t: Tick,
        s: &State,
        sp: &Setpoint,
        p: &Params,
        _d: &mut Debug,
    ) -> Command {
        let Some(pos) = s.position_world_m else {
            return Command::Hover;
        };
        let k = p.get_or("k", 1.0);
        let a = [
            k * (sp.position_world_m[0] - pos[0]),
            k * (sp.position_world_m[1] - pos[1]),
        ];
        adis_controllers::accel_to_command(s, &s.limits, a, 0.0, sp.yaw_rad)
    }
}

fn step<C: Controller + Default + 'static>(
    c: C,
    k: Option<f32>,
    to: [f32; 3],
) -> (f32, Option<f32>) {
    let mut sim = Harness::new(c);
    sim.take_off();
    if let Some(k) = k {
        sim.set_param("k", k);
    }
    let from = sim.truth().position_m;
    sim.set_setpoint(to);
    let t = sim.run_for(Seconds(12.0));
    (t.overshoot(from, to), t.settling_time_s(to, 0.05))
}

#[test]
fn toward_is_damped_over_its_gain_range_and_the_old_law_is_not() {
    let one = [1.0, 0.0, 1.0];
    let (old, _) = step(Proportional, None, one);
    let (new, settled) = step(Toward, None, one);
    eprintln!(
        "1 m step: overshoot {:.0} % (proportional), {:.1} % (toward, settled in {settled:?} s)",
        old * 100.0,
        new * 100.0
    );
    assert!(old > 0.25, "the undamped law overshoots: {old}");
    assert!(new <= 0.10, "{new}");
    // `set k 1.5`, then a move to x = -0.5 went to -0.79 with the old law.
    let back = [-0.5, 0.0, 1.0];
    let (old, _) = step(Proportional, Some(1.5), back);
    assert!(old > 0.25, "{old}");
    // Any k, in and out of the range (clamped): at most 10 %, settled within 5 cm in 8 s.
    for k in [0.1, 0.5, 1.0, 1.5, 2.0, 3.0, 10.0] {
        for to in [one, back, [0.7, -0.7, 1.0], [0.0, 0.0, 1.5]] {
            let (o, settled) = step(Toward, Some(k), to);
            eprintln!(
                "k {k}: to {to:?}: overshoot {:.1} %, settled in {settled:?} s",
                o * 100.0
            );
            assert!(o <= 0.10, "k {k} to {to:?}: {o}");
            assert!(
                settled.is_some_and(|s| s <= 8.0),
                "k {k} to {to:?}: {settled:?}"
            );
        }
    }
}
