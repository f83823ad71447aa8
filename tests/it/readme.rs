//! The README cannot drift from the programs it describes.
//!
//! - Every command line of its shell blocks that runs `adis`, `adis-fw`, `chroot-image/build.sh`,
//!   `chroot-image/install.sh` or `scripts/*.sh` names subcommands and options that the program's
//!   own `--help` lists; every `cargo ... -p NAME --features F` names a workspace package and
//!   one of its features.
//! - Its table of `adis-fw`'s configuration keys lists every key the firmware reads, no other,
//!   and with the firmware's defaults: a file made of the table's defaults parses to the same
//!   configuration as a file that gives only the required keys.
//!
//! The oracle is the programs themselves (their `--help`, serde's own list of each section's
//! fields), not a list kept here.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The fenced blocks of a Markdown text with their info string: (lang, first line number, body).
fn blocks(md: &str) -> Vec<(String, usize, String)> {
    let mut out = Vec::new();
    let mut cur: Option<(String, usize, String)> = None;
    for (i, line) in md.lines().enumerate() {
        let t = line.trim_start();
        if let Some(rest) = t.strip_prefix("```") {
            match cur.take() {
                Some(b) => out.push(b),
                None => cur = Some((rest.trim().to_string(), i + 2, String::new())),
            }
        } else if let Some(b) = cur.as_mut() {
            b.2.push_str(line);
            b.2.push('\n');
        }
    }
    out
}

/// Shell words of one line, quotes removed, a trailing comment dropped. Good enough for the
/// README's one-line commands (no here-documents, no nested quotes).
fn words(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut w = String::new();
    let mut in_word = false;
    let mut quote: Option<char> = None;
    for c in line.chars() {
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => w.push(c),
            None => match c {
                '\'' | '"' => {
                    quote = Some(c);
                    in_word = true;
                }
                '#' if !in_word => break,
                c if c.is_whitespace() => {
                    if in_word {
                        out.push(std::mem::take(&mut w));
                        in_word = false;
                    }
                }
                c => {
                    w.push(c);
                    in_word = true;
                }
            },
        }
    }
    if in_word {
        out.push(w);
    }
    out
}

/// Commands of a shell block: continuation lines joined, split at `&&`, `||`, `;`, `|`, `&`.
fn commands(body: &str) -> Vec<Vec<String>> {
    let joined = body.replace("\\\n", " ");
    let mut out = Vec::new();
    for line in joined.lines() {
        let line = line.trim_start().trim_start_matches("$ ");
        let mut cur = Vec::new();
        for w in words(line) {
            if ["&&", "||", ";", "|", "&"].contains(&w.as_str()) {
                out.push(std::mem::take(&mut cur));
            } else if let Some(stripped) = w.strip_suffix(';').or_else(|| w.strip_suffix('&')) {
                if !stripped.is_empty() {
                    cur.push(stripped.to_string());
                }
                out.push(std::mem::take(&mut cur));
            } else {
                cur.push(w);
            }
        }
        out.push(cur);
    }
    out.retain(|c| !c.is_empty());
    // Leading environment assignments and sudo are not the program.
    for c in &mut out {
        while c
            .first()
            .is_some_and(|w| w == "sudo" || (w.contains('=') && !w.starts_with('-')))
        {
            c.remove(0);
        }
    }
    out.retain(|c| !c.is_empty());
    out
}

/// `--help` of a program with some subcommand words, cached.
struct Helps {
    cache: HashMap<(String, Vec<String>), Option<String>>,
}

impl Helps {
    fn get(&mut self, prog: &str, sub: &[String]) -> Option<String> {
        let key = (prog.to_string(), sub.to_vec());
        if let Some(h) = self.cache.get(&key) {
            return h.clone();
        }
        let mut cmd = if prog.ends_with(".sh") {
            let mut c = Command::new("bash");
            c.arg(repo().join(prog));
            c
        } else {
            Command::new(prog)
        };
        let out = cmd.args(sub).arg("--help").output().unwrap();
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        let h = out.status.success().then_some(text);
        self.cache.insert(key, h.clone());
        h
    }
}

/// The subcommand names a clap help lists under `Commands:`.
fn subcommands(help: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut on = false;
    for l in help.lines() {
        if l.trim_end() == "Commands:" {
            on = true;
            continue;
        }
        if on {
            if l.trim().is_empty() || !l.starts_with("  ") {
                on = false;
                continue;
            }
            if let Some(w) = l.split_whitespace().next() {
                out.insert(w.trim_end_matches(',').to_string());
            }
        }
    }
    out
}

/// `--flag` (or `-f`) of a word, without a `=value`.
fn flag(w: &str) -> Option<&str> {
    if w.starts_with("--") && w.len() > 2 {
        Some(w.split('=').next().unwrap())
    } else if w.starts_with('-') && w.len() == 2 && w.as_bytes()[1].is_ascii_alphabetic() {
        Some(w)
    } else {
        None
    }
}

/// Whether `help` lists `flag` as an option (a whole word, not a prefix of a longer one).
fn lists(help: &str, flag: &str) -> bool {
    help.match_indices(flag).any(|(i, _)| {
        let after = help[i + flag.len()..].chars().next();
        let before = help[..i].chars().next_back();
        !matches!(after, Some(c) if c.is_ascii_alphanumeric() || c == '-' || c == '_')
            && !matches!(before, Some(c) if c.is_ascii_alphanumeric() || c == '-')
    })
}

/// Workspace packages and their features, from `cargo metadata`.
fn packages() -> BTreeMap<String, BTreeSet<String>> {
    let out = Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--no-deps",
            "--format-version",
            "1",
            "--offline",
        ])
        .current_dir(repo())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    v["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let feats = p["features"].as_object().unwrap().keys().cloned().collect();
            (p["name"].as_str().unwrap().to_string(), feats)
        })
        .collect()
}

/// The problems of one command of a Markdown file (empty: fine).
fn check_command(
    c: &[String],
    helps: &mut Helps,
    pkgs: &BTreeMap<String, BTreeSet<String>>,
) -> Vec<String> {
    let prog = c[0].trim_start_matches("./");
    let bin = match prog {
        "adis" | "target/release/adis" | "target/debug/adis" => {
            Some(adis_tests::common::adis_bin().to_string())
        }
        "adis-fw" | "target/release/adis-fw" | "target/debug/adis-fw" => {
            Some(adis_tests::common::adis_fw_bin().to_string())
        }
        "chroot-image/build.sh" | "chroot-image/install.sh" => Some(prog.to_string()),
        "bash" | "sh" if c.len() > 1 && c[1].trim_start_matches("./").starts_with("scripts/") => {
            return check_command(&c[1..], helps, pkgs)
        }
        p if p.starts_with("scripts/") && p.ends_with(".sh") => Some(p.to_string()),
        _ => None,
    };
    let mut bad = Vec::new();
    if prog == "cargo" {
        let mut pkg = None;
        for (i, w) in c.iter().enumerate() {
            if w == "-p" || w == "--package" {
                pkg = c.get(i + 1).cloned();
                if let Some(p) = &pkg {
                    if !pkgs.contains_key(p) {
                        bad.push(format!("no workspace package {p}"));
                    }
                }
            }
            if w == "--features" || w == "-F" {
                for f in c.get(i + 1).map(|s| s.as_str()).unwrap_or("").split(',') {
                    let (p, f) = match f.split_once('/') {
                        Some((p, f)) => (Some(p.to_string()), f),
                        None => (pkg.clone(), f),
                    };
                    let p = p.unwrap_or_else(|| "adis".into());
                    if !pkgs.get(&p).is_some_and(|fs| fs.contains(f)) {
                        bad.push(format!("package {p} has no feature {f}"));
                    }
                }
            }
        }
        return bad;
    }
    let Some(bin) = bin else { return bad };
    if prog.starts_with("scripts/") && !["scripts/setup.sh"].contains(&prog) {
        // demo.sh passes its arguments to `adis demo`, test.sh takes none.
        if prog == "scripts/demo.sh" {
            let mut demo = vec!["adis".to_string(), "demo".to_string()];
            demo.extend(c[1..].iter().cloned());
            return check_command(&demo, helps, pkgs);
        }
        if c.len() > 1 {
            bad.push(format!("{prog} takes no arguments"));
        }
        return bad;
    }
    // Descend through the subcommands the help lists.
    let mut sub: Vec<String> = Vec::new();
    let Some(mut help) = helps.get(&bin, &sub) else {
        return vec![format!("{prog} --help fails")];
    };
    for w in &c[1..] {
        let subs = subcommands(&help);
        if subs.is_empty() || w.starts_with('-') {
            break;
        }
        if !subs.contains(w.as_str()) {
            bad.push(format!("{prog} {} has no subcommand {w}", sub.join(" ")));
            return bad;
        }
        sub.push(w.clone());
        help = match helps.get(&bin, &sub) {
            Some(h) => h,
            None => return vec![format!("{prog} {} --help fails", sub.join(" "))],
        };
    }
    if !subcommands(&help).is_empty() && c.len() == 1 + sub.len() {
        bad.push(format!("{prog} {} needs a subcommand", sub.join(" ")));
    }
    for w in &c[1 + sub.len()..] {
        if let Some(f) = flag(w) {
            if !lists(&help, f) {
                bad.push(format!("{prog} {} does not take {f}", sub.join(" ")));
            }
        }
    }
    bad
}

/// Every problem of the shell blocks of one Markdown file, with its line.
fn check_file(path: &Path) -> (usize, Vec<String>) {
    let md = std::fs::read_to_string(path).unwrap();
    let mut helps = Helps {
        cache: HashMap::new(),
    };
    let pkgs = packages();
    let mut n = 0;
    let mut bad = Vec::new();
    for (lang, line, body) in blocks(&md) {
        if !["sh", "bash", "console", "shell"].contains(&lang.as_str()) {
            continue;
        }
        for c in commands(&body) {
            n += 1;
            for b in check_command(&c, &mut helps, &pkgs) {
                bad.push(format!(
                    "{}: block at line {line}: `{}`: {b}",
                    path.display(),
                    c.join(" ")
                ));
            }
        }
    }
    (n, bad)
}

#[test]
fn readme_commands_use_what_their_help_lists() {
    let mut total = 0;
    let mut bad = Vec::new();
    let mut files = vec![repo().join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(repo().join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    files.extend(docs);
    for f in &files {
        let (n, b) = check_file(f);
        total += n;
        bad.extend(b);
    }
    eprintln!(
        "{total} commands in {} files checked against --help",
        files.len()
    );
    assert!(
        total > 50,
        "found only {total} commands: the parser is broken"
    );
    assert!(
        bad.is_empty(),
        "{} problems:\n{}",
        bad.len(),
        bad.join("\n")
    );
}

/// The checker itself finds drift: a made-up option, subcommand, package and feature.
#[test]
fn the_checker_finds_made_up_options_and_packages() {
    let mut helps = Helps {
        cache: HashMap::new(),
    };
    let pkgs = packages();
    let check = |line: &str, helps: &mut Helps| {
        commands(line)
            .iter()
            .flat_map(|c| check_command(c, helps, &pkgs))
            .collect::<Vec<_>>()
    };
    assert!(check("adis demo --headless --duration 30", &mut helps).is_empty());
    assert!(check("adis navdata decode --json f.adisnav", &mut helps).is_empty());
    assert!(check("cargo build -p adis --features kinect", &mut helps).is_empty());
    for wrong in [
        "adis demo --headles",
        "adis demo --headless --durations 30",
        "adis nonsense --x",
        "adis navdata decod f",
        "adis-fw --chek-config x.toml",
        "cargo build -p adis-nonsense",
        "cargo build -p adis --features kinekt",
        "chroot-image/build.sh --lab x.toml --sof-float",
        "X=1 sudo adis demo --headles # a comment --not-a-flag",
    ] {
        assert!(!check(wrong, &mut helps).is_empty(), "{wrong} passed");
    }
    assert!(check("adis demo --headless # --not-a-flag", &mut helps).is_empty());
}

// ---- adis-fw's configuration table ----

/// Serde's own list of a struct's fields: a deserializer that asks for a struct and records
/// the names it is given.
mod fields {
    use serde::de::{self, Deserializer, Visitor};

    #[derive(Debug)]
    pub struct Recorder(pub Vec<&'static str>);

    #[derive(Debug)]
    pub struct Stop;
    impl std::fmt::Display for Stop {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("recorded")
        }
    }
    impl std::error::Error for Stop {}
    impl de::Error for Stop {
        fn custom<T: std::fmt::Display>(_: T) -> Self {
            Stop
        }
    }

    impl<'de> Deserializer<'de> for &mut Recorder {
        type Error = Stop;
        fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, Stop> {
            Err(Stop)
        }
        fn deserialize_struct<V: Visitor<'de>>(
            self,
            _: &'static str,
            fields: &'static [&'static str],
            _: V,
        ) -> Result<V::Value, Stop> {
            self.0.extend_from_slice(fields);
            Err(Stop)
        }
        serde::forward_to_deserialize_any! {
            bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes
            byte_buf option unit unit_struct newtype_struct seq tuple tuple_struct map enum
            identifier ignored_any
        }
    }

    pub fn of<'de, T: serde::Deserialize<'de>>() -> Vec<&'static str> {
        let mut r = Recorder(Vec::new());
        let _ = T::deserialize(&mut r);
        r.0
    }
}

/// Every key `adis-fw` reads, as `key` or `section.key`, from the configuration's types.
fn firmware_keys() -> BTreeSet<String> {
    use drone_fw::runtime::config::*;
    let mut keys = BTreeSet::new();
    let sections: [(&str, Vec<&'static str>); 6] = [
        ("drone", fields::of::<DroneSection>()),
        ("link", fields::of::<LinkSection>()),
        ("console", fields::of::<ConsoleSection>()),
        ("failsafe", fields::of::<FailsafeSection>()),
        ("limits", fields::of::<LimitsSection>()),
        ("flight_volume", fields::of::<FlightVolumeSection>()),
    ];
    let top = fields::of::<FileConfig>();
    for f in &top {
        if !sections.iter().any(|(s, _)| s == f) {
            keys.insert(f.to_string());
        }
    }
    for (s, fs) in &sections {
        assert!(top.contains(s), "{s} is not a section of the file");
        for f in fs {
            keys.insert(format!("{s}.{f}"));
        }
    }
    keys
}

/// The README's table of configuration keys: key -> default (a TOML value, or `required`).
fn readme_table() -> BTreeMap<String, String> {
    let md = std::fs::read_to_string(repo().join("README.md")).unwrap();
    let start = md
        .find("<!-- adis-fw keys -->")
        .expect("README: no <!-- adis-fw keys --> table");
    let mut rows = BTreeMap::new();
    for l in md[start..].lines().skip(1) {
        let l = l.trim();
        if !l.starts_with('|') {
            if rows.is_empty() {
                continue;
            }
            break;
        }
        let cells: Vec<&str> = l.trim_matches('|').split('|').map(str::trim).collect();
        let key = cells[0].trim_matches('`');
        if key == "key" || key.starts_with("---") {
            continue;
        }
        let default = cells[1].trim_matches('`').to_string();
        assert!(
            rows.insert(key.to_string(), default).is_none(),
            "README lists {key} twice"
        );
    }
    rows
}

/// A TOML file from (section.key, value) pairs.
fn toml_of(pairs: &BTreeMap<String, String>) -> String {
    let mut top = String::new();
    let mut sections: BTreeMap<&str, String> = BTreeMap::new();
    for (k, v) in pairs {
        match k.split_once('.') {
            Some((s, f)) => sections
                .entry(s)
                .or_default()
                .push_str(&format!("{f} = {v}\n")),
            None => top.push_str(&format!("{k} = {v}\n")),
        }
    }
    for (s, body) in sections {
        top.push_str(&format!("[{s}]\n{body}"));
    }
    top
}

#[test]
fn readme_lists_every_firmware_key_with_its_default() {
    let table = readme_table();
    let keys = firmware_keys();
    let listed: BTreeSet<String> = table.keys().cloned().collect();
    let missing: Vec<_> = keys.difference(&listed).collect();
    let extra: Vec<_> = listed.difference(&keys).collect();
    assert!(
        missing.is_empty() && extra.is_empty(),
        "README's adis-fw key table: missing {missing:?}, not read by adis-fw {extra:?}"
    );
    // The required keys, with example values; the defaults from the table.
    let required: BTreeMap<String, String> = [
        ("drone_id", "1"),
        ("marker_ids", "[1]"),
        ("link.key_file", "\"lab.key\""),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect();
    for k in required.keys() {
        assert_eq!(table[k], "required", "{k} has no default");
    }
    let mut full = required.clone();
    for (k, v) in &table {
        if v != "required" && v != "none" {
            full.insert(k.clone(), v.clone());
        }
    }
    let parse = |text: &str| -> drone_fw::runtime::config::FileConfig {
        toml::from_str(text).unwrap_or_else(|e| panic!("{e}\n{text}"))
    };
    let with_defaults = format!("{:?}", parse(&toml_of(&full)));
    let minimal = format!("{:?}", parse(&toml_of(&required)));
    assert_eq!(
        with_defaults, minimal,
        "a default in the README's table is not adis-fw's"
    );
}

/// The table test can fail: a wrong default is seen.
#[test]
fn a_wrong_default_differs() {
    let base: BTreeMap<String, String> = [
        ("drone_id", "1"),
        ("marker_ids", "[1]"),
        ("link.key_file", "\"lab.key\""),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect();
    let mut wrong = base.clone();
    wrong.insert("failsafe.fix_hover_ms".into(), "400".into());
    let a: drone_fw::runtime::config::FileConfig = toml::from_str(&toml_of(&base)).unwrap();
    let b: drone_fw::runtime::config::FileConfig = toml::from_str(&toml_of(&wrong)).unwrap();
    assert_ne!(format!("{a:?}"), format!("{b:?}"));
    assert!(firmware_keys().contains("failsafe.fix_hover_ms"));
    assert!(firmware_keys().contains("yaw_offset_rad"));
}

// ---- the README's first flight, as far as it runs without a drone ----

/// The README's step 6 on `labs/lab.example.toml`: with two calibrated cameras (the synthetic
/// camera's calibration, `adis calibrate --synthetic`) and a lab key beside it, `adis localize
/// --check` accepts the example lab, reports its overlap, and warns that the webcams are not
/// on this computer; with a camera file missing it refuses the lab, naming the camera.
#[test]
fn the_example_lab_passes_the_readme_check() {
    let adis = adis_tests::common::adis_bin();
    let dir = std::env::temp_dir().join(format!("adis-readme-lab-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(repo().join("labs/lab.example.toml"), dir.join("lab.toml")).unwrap();
    let out = Command::new(adis)
        .args(["calibrate", "--synthetic", "--out"])
        .arg(dir.join("cam1.toml"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let key = dir.join("my-lab.key");
    std::fs::write(&key, format!("{}\n", "5a".repeat(32))).unwrap();
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    let check = || {
        let out = Command::new(adis)
            .args(["localize", "--config", "lab.toml", "--check"])
            .current_dir(&dir)
            .output()
            .unwrap();
        (
            out.status.code(),
            format!(
                "{}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ),
        )
    };
    // Camera 2's file is missing: refused, naming it.
    let (code, text) = check();
    assert_ne!(code, Some(0), "{text}");
    assert!(text.contains("cam2.toml"), "{text}");
    std::fs::copy(dir.join("cam1.toml"), dir.join("cam2.toml")).unwrap();
    let (code, text) = check();
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("2 cameras") && text.contains("1 drones"),
        "{text}"
    );
    assert!(text.contains("overlap cameras 1 and 2"), "{text}");
    if !Path::new("/dev/video0").exists() {
        assert!(
            text.contains("/dev/video0"),
            "no warning for the absent webcam: {text}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
