//! `LinkKey::from_file` on what is not a key file: refused without blocking or reading it
//! whole (`key_file = /dev/urandom` hung `adis-fw --check-config`: the loader read the whole
//! "file").

use navdata::link::{KeyFileError, LinkKey, MAX_KEY_FILE_BYTES};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("navdata-keyfile-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `from_file` on another thread, given 5 s: a blocked loader fails the test instead of
/// hanging the suite.
fn load(p: &Path) -> Result<LinkKey, KeyFileError> {
    let (tx, rx) = std::sync::mpsc::channel();
    let p = p.to_path_buf();
    std::thread::spawn(move || {
        let _ = tx.send(LinkKey::from_file(&p));
    });
    rx.recv_timeout(Duration::from_secs(5))
        .expect("LinkKey::from_file blocked for 5 s")
}

#[test]
fn devices_fifos_and_directories_are_refused_at_once() {
    let d = dir("special");
    let t0 = Instant::now();
    for (p, kind) in [
        (PathBuf::from("/dev/urandom"), "a character device"),
        (PathBuf::from("/dev/zero"), "a character device"),
        (d.clone(), "a directory"),
    ] {
        let e = load(&p).unwrap_err();
        assert!(
            matches!(&e, KeyFileError::NotAFile { kind: k, .. } if *k == kind),
            "{}: {e:?}",
            p.display()
        );
        assert!(e.to_string().contains("not a regular file"), "{e}");
        assert_eq!(e.path(), p.as_path());
    }
    // A FIFO nobody writes to: opening it for reading would wait for a writer.
    let fifo = d.join("fifo.key");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    if made.is_ok_and(|s| s.success()) {
        let e = load(&fifo).unwrap_err();
        assert!(
            matches!(&e, KeyFileError::NotAFile { kind: "a FIFO", .. }),
            "{e:?}"
        );
    }
    assert!(t0.elapsed() < Duration::from_secs(5));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn large_files_are_refused_after_a_few_hundred_bytes() {
    let d = dir("large");
    let key = "ab".repeat(32);
    // Whitespace around a key is fine up to the limit.
    let ok = d.join("padded.key");
    let padded = format!("{key}{}", " ".repeat(MAX_KEY_FILE_BYTES - key.len()));
    std::fs::write(&ok, &padded).unwrap();
    assert!(load(&ok).is_ok());
    let big = d.join("big.key");
    std::fs::write(&big, format!("{padded} ")).unwrap();
    let e = load(&big).unwrap_err();
    assert!(
        matches!(
            e,
            KeyFileError::TooLarge {
                max: MAX_KEY_FILE_BYTES,
                ..
            }
        ),
        "{e:?}"
    );
    // 64 MiB of digits: refused without reading them (the limit, not the size, bounds it).
    let huge = d.join("huge.key");
    let f = std::fs::File::create(&huge).unwrap();
    f.set_len(64 << 20).unwrap();
    assert!(matches!(
        load(&huge).unwrap_err(),
        KeyFileError::TooLarge { .. }
    ));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_symlink_to_a_key_file_is_followed_and_loads() {
    let d = dir("link");
    let real = d.join("real.key");
    std::fs::write(&real, format!("{}\n", "cd".repeat(32))).unwrap();
    let link = d.join("lab.key");
    std::os::unix::fs::symlink(&real, &link).unwrap();
    assert_eq!(
        load(&link).unwrap().fingerprint(),
        LinkKey::from_bytes([0xcd; 32]).fingerprint()
    );
    let _ = std::fs::remove_dir_all(&d);
}
