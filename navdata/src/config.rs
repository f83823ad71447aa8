//! The drone's configuration as text: the `key = value` dump it sends on TCP 5559 after
//! `AT*CTRL=seq,4,0` (lines ended by `\n`, the whole dump ended by a NUL byte) and the
//! `/data/config.ini` file it is stored in (`[section]` headers, `key = value` lines).
//!
//! Keys are `section:name` (`general:navdata_demo`), as `AT*CONFIG` names them.

/// Why a configuration line was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// A line has no `=`.
    #[error("line {line}: no '=' in a `key = value` line")]
    MissingEquals {
        /// 1-based line number.
        line: usize,
    },
    /// A key is empty.
    #[error("line {line}: empty key")]
    EmptyKey {
        /// 1-based line number.
        line: usize,
    },
    /// A `key = value` line of an ini file appears before any `[section]`.
    #[error("line {line}: setting outside any [section]")]
    NoSection {
        /// 1-based line number.
        line: usize,
    },
    /// A `[section` header is not closed.
    #[error("line {line}: unterminated [section] header")]
    BadSection {
        /// 1-based line number.
        line: usize,
    },
}

/// One setting: `section` and `name` (a dump's `section:name` key split at the first `:`;
/// `section` is empty for a key without `:`), and the value with surrounding spaces removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Setting<'a> {
    /// Section, such as `general`.
    pub section: &'a str,
    /// Name within the section, such as `navdata_demo`.
    pub name: &'a str,
    /// Value text, such as `FALSE` or `{ 1.0 2.0 3.0 }`.
    pub value: &'a str,
}

fn split_line(line: &str, n: usize) -> Result<(&str, &str), ConfigError> {
    let (k, v) = line
        .split_once('=')
        .ok_or(ConfigError::MissingEquals { line: n })?;
    let k = k.trim();
    if k.is_empty() {
        return Err(ConfigError::EmptyKey { line: n });
    }
    Ok((k, v.trim()))
}

/// Parses a TCP 5559 dump (`section:name = value` lines; reading stops at the first NUL).
/// Blank lines are skipped.
pub fn parse_dump(text: &str) -> impl Iterator<Item = Result<Setting<'_>, ConfigError>> {
    let text = text.split('\0').next().unwrap_or("");
    text.lines().enumerate().filter_map(|(i, raw)| {
        let line = raw.trim();
        if line.is_empty() {
            return None;
        }
        Some(split_line(line, i + 1).map(|(k, value)| {
            let (section, name) = k.split_once(':').unwrap_or(("", k));
            Setting {
                section,
                name,
                value,
            }
        }))
    })
}

/// Parses a `config.ini` (`[section]` headers, `name = value` lines, blank lines skipped).
pub fn parse_ini(text: &str) -> IniSettings<'_> {
    IniSettings {
        lines: text.lines().enumerate(),
        section: None,
    }
}

/// Iterator over the settings of an ini file.
#[derive(Debug, Clone)]
pub struct IniSettings<'a> {
    lines: core::iter::Enumerate<core::str::Lines<'a>>,
    section: Option<&'a str>,
}

impl<'a> Iterator for IniSettings<'a> {
    type Item = Result<Setting<'a>, ConfigError>;

    fn next(&mut self) -> Option<Self::Item> {
        for (i, raw) in self.lines.by_ref() {
            let line = raw.trim();
            let n = i + 1;
            if line.is_empty() || line.starts_with(';') || line.starts_with('#') {
                continue;
            }
            if let Some(rest) = line.strip_prefix('[') {
                match rest.strip_suffix(']') {
                    Some(s) => {
                        self.section = Some(s.trim());
                        continue;
                    }
                    None => return Some(Err(ConfigError::BadSection { line: n })),
                }
            }
            let Some(section) = self.section else {
                return Some(Err(ConfigError::NoSection { line: n }));
            };
            return Some(split_line(line, n).map(|(name, value)| Setting {
                section,
                name,
                value,
            }));
        }
        None
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::indexing_slicing)]
    use super::*;

    const INI: &str = include_str!("../tests/fixtures/drone-config-fw2.3.3.ini");

    #[test]
    fn fixture_ini_values() {
        let mut n = 0;
        let mut found = heapless::Vec::<(&str, &str), 8>::new();
        for s in parse_ini(INI) {
            let s = s.unwrap();
            n += 1;
            match (s.section, s.name) {
                ("control", "euler_angle_max")
                | ("control", "control_vz_max")
                | ("control", "control_yaw")
                | ("control", "altitude_max")
                | ("general", "navdata_demo") => found.push((s.name, s.value)).unwrap(),
                _ => {}
            }
        }
        assert!(n > 80, "{n} settings");
        assert_eq!(
            found.as_slice(),
            &[
                ("navdata_demo", "FALSE"),
                ("altitude_max", "3000"),
                ("euler_angle_max", "2.0943952e-01"),
                ("control_vz_max", "7.0000000e+02"),
                ("control_yaw", "1.7453293e+00"),
            ]
        );
    }

    #[test]
    fn dump_lines_and_errors() {
        let dump = "general:navdata_demo = TRUE\ncontrol:altitude_max = 3000\n\0garbage";
        let v: heapless::Vec<_, 4> = parse_dump(dump).collect();
        assert_eq!(v.len(), 2);
        assert_eq!(
            v[0],
            Ok(Setting {
                section: "general",
                name: "navdata_demo",
                value: "TRUE"
            })
        );
        let e: heapless::Vec<_, 4> = parse_dump("x\n = 3").collect();
        assert_eq!(e[0], Err(ConfigError::MissingEquals { line: 1 }));
        assert_eq!(e[1], Err(ConfigError::EmptyKey { line: 2 }));
        let e: heapless::Vec<_, 4> = parse_ini("a = 1\n[b\n").collect();
        assert_eq!(e[0], Err(ConfigError::NoSection { line: 1 }));
        assert_eq!(e[1], Err(ConfigError::BadSection { line: 2 }));
    }
}
