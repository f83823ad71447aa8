//! The simulated drone's configuration: every key of a real firmware 2.3.3 `config.ini`
//! (shared/fixtures/drone-config-fw2.3.3.ini), plus the runtime keys the live 5559 dump carries,
//! with typed readers for the keys the simulator acts on.

use navdata::config::{parse_ini, ConfigError};

const DEFAULT_INI: &str = include_str!("default-config.ini");

/// Keys a live drone reports that `config.ini` does not store.
const RUNTIME_DEFAULTS: &[(&str, &str)] = &[
    ("general:navdata_options", "65537"),
    ("custom:application_id", "00000000"),
    ("custom:profile_id", "00000000"),
    ("custom:session_id", "00000000"),
    // The live stream's codec (SDK 2.0 `ardrone_api.h`: H264_360P_CODEC = 0x81, the default).
    ("video:video_codec", "129"),
];

/// An ordered `section:name -> value` store.
#[derive(Debug, Clone)]
pub struct ConfigStore {
    entries: Vec<(String, String)>,
}

impl Default for ConfigStore {
    fn default() -> Self {
        // The bundled file is known good (a unit test parses it); a bad line is skipped.
        Self::from_ini(DEFAULT_INI).unwrap_or_else(|_| ConfigStore {
            entries: Vec::new(),
        })
    }
}

impl ConfigStore {
    /// Loads an ini file and adds the runtime keys it lacks.
    pub fn from_ini(text: &str) -> Result<Self, ConfigError> {
        let mut entries = Vec::new();
        for s in parse_ini(text) {
            let s = s?;
            entries.push((format!("{}:{}", s.section, s.name), s.value.to_string()));
        }
        let mut store = ConfigStore { entries };
        for (k, v) in RUNTIME_DEFAULTS {
            if store.get(k).is_none() {
                store.set(k, v);
            }
        }
        Ok(store)
    }

    /// The value of `key` (`section:name`).
    pub fn get(&self, key: &str) -> Option<&str> {
        self.entries
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    /// Sets `key`; a new key is appended.
    pub fn set(&mut self, key: &str, value: &str) {
        match self.entries.iter_mut().find(|(k, _)| k == key) {
            Some(e) => e.1 = value.to_string(),
            None => self.entries.push((key.to_string(), value.to_string())),
        }
    }

    /// A float key, or `default` when missing or unparsable.
    pub fn f64(&self, key: &str, default: f64) -> f64 {
        self.get(key)
            .and_then(|v| v.trim().parse::<f64>().ok())
            .filter(|v| v.is_finite())
            .unwrap_or(default)
    }

    /// A boolean key (`TRUE`/`FALSE`).
    pub fn bool(&self, key: &str, default: bool) -> bool {
        match self.get(key).map(str::trim) {
            Some(v) if v.eq_ignore_ascii_case("TRUE") => true,
            Some(v) if v.eq_ignore_ascii_case("FALSE") => false,
            _ => default,
        }
    }

    /// The dump the drone sends on TCP 5559: `key = value` lines, then a NUL byte.
    pub fn dump(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.entries.len() * 40);
        for (k, v) in &self.entries {
            out.extend_from_slice(k.as_bytes());
            out.extend_from_slice(b" = ");
            out.extend_from_slice(v.as_bytes());
            out.push(b'\n');
        }
        out.push(0);
        out
    }

    /// Number of keys.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether the store is empty.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_fixture_values() {
        let c = ConfigStore::from_ini(DEFAULT_INI).unwrap();
        assert!(c.len() > 85);
        assert_eq!(c.f64("control:euler_angle_max", 0.0), 0.209_439_52);
        assert_eq!(c.f64("control:control_vz_max", 0.0), 700.0);
        assert_eq!(c.f64("control:control_yaw", 0.0), 1.745_329_3);
        assert_eq!(c.f64("control:altitude_max", 0.0), 3000.0);
        assert!(!c.bool("general:navdata_demo", true));
        assert_eq!(c.get("general:navdata_options"), Some("65537"));
        let dump = c.dump();
        assert_eq!(dump.last(), Some(&0));
        let text = std::str::from_utf8(&dump[..dump.len() - 1]).unwrap();
        assert!(text.contains("general:com_watchdog = 2\n"));
        let back: Vec<_> = navdata::config::parse_dump(text)
            .map(Result::unwrap)
            .collect();
        assert_eq!(back.len(), c.len());
    }
}
