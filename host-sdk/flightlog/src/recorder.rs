//! The flight log of a running program: a [`Recorder`] owns a [`FlightLog`] on its own thread,
//! and [`Tap`]s (cheap clones, any thread or task) hand it what the program receives and
//! sends. A tap never blocks and never does IO: it stamps the message with the wall clock and
//! puts it on a bounded queue; a full queue (the disk stalled for seconds) drops the message
//! and counts it, and [`Recorder::finish`] reports the count.
//!
//! `adis localize`, `adis fly`, `adis viz`, `adis demo` and `adis record` all record this
//! way; the file helpers ([`log_path`], [`open_file`]) give every run the same layout:
//! `logs/PROGRAM-YYYYMMDD-HHMMSS.mcap` unless told otherwise.

use super::{schema::Schema, FlightLog, LogError};
use navdata::link::{Header, Message};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, SyncSender, TrySendError};
use std::sync::Arc;

/// Messages a recorder queues before a tap drops (about a minute of a two-drone lab).
pub const QUEUE: usize = 16_384;

enum Entry {
    Link(u64, Header, Box<Message>),
    Value(u64, String, &'static Schema, serde_json::Value),
    Stop,
}

/// A handle that records into a [`Recorder`]'s log, or nowhere ([`Tap::none`]).
#[derive(Clone, Default)]
pub struct Tap {
    tx: Option<SyncSender<Entry>>,
    dropped: Arc<AtomicU64>,
}

impl std::fmt::Debug for Tap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tap")
            .field("recording", &self.tx.is_some())
            .finish_non_exhaustive()
    }
}

impl Tap {
    /// A tap that records nothing (a run with `--no-log`).
    pub fn none() -> Tap {
        Tap::default()
    }

    /// Whether this tap goes to a log.
    pub fn is_recording(&self) -> bool {
        self.tx.is_some()
    }

    fn put(&self, e: Entry) {
        if let Some(tx) = &self.tx {
            match tx.try_send(e) {
                Ok(()) => {}
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    /// Records a link message (received and authenticated, or sent) now, on its topic.
    pub fn link(&self, header: &Header, message: &Message) {
        if self.tx.is_some() {
            self.put(Entry::Link(
                super::now_ns(),
                *header,
                Box::new(message.clone()),
            ));
        }
    }

    /// [`Tap::link`] for a message the caller already owns (no copy).
    pub fn link_owned(&self, header: &Header, message: Message) {
        if self.tx.is_some() {
            self.put(Entry::Link(super::now_ns(), *header, Box::new(message)));
        }
    }

    /// Records any JSON value now on `topic` (e.g. the simulator's ground truth).
    pub fn value(&self, topic: &str, schema: &'static Schema, value: serde_json::Value) {
        if self.tx.is_some() {
            self.put(Entry::Value(
                super::now_ns(),
                topic.to_string(),
                schema,
                value,
            ));
        }
    }
}

/// What a finished recording wrote.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Recorded {
    /// Messages per topic.
    pub counts: BTreeMap<String, u64>,
    /// Messages a full queue dropped.
    pub dropped: u64,
}

/// What the writer thread returns: the sink and the counts per topic.
type Written<W> = Result<(W, BTreeMap<String, u64>), LogError>;

/// A flight log written on its own thread.
pub struct Recorder<W: Write + Seek + Send + 'static> {
    tx: SyncSender<Entry>,
    dropped: Arc<AtomicU64>,
    thread: std::thread::JoinHandle<Written<W>>,
}

impl<W: Write + Seek + Send + 'static> std::fmt::Debug for Recorder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder").finish_non_exhaustive()
    }
}

impl<W: Write + Seek + Send + 'static> Recorder<W> {
    /// Starts writing `log` on a thread of its own.
    pub fn start(mut log: FlightLog<W>) -> std::io::Result<Recorder<W>> {
        let (tx, rx) = mpsc::sync_channel::<Entry>(QUEUE);
        let thread = std::thread::Builder::new()
            .name("flight-log".into())
            .spawn(move || {
                // A write error ends the recording (the disk is full or gone); what was
                // written up to the last complete chunk stays readable.
                while let Ok(e) = rx.recv() {
                    match e {
                        Entry::Link(t, h, m) => log.record_link(t, &h, &m)?,
                        Entry::Value(t, topic, schema, v) => log.record(t, &topic, schema, &v)?,
                        Entry::Stop => break,
                    }
                }
                let counts = log.counts().clone();
                Ok((log.finish()?, counts))
            })?;
        Ok(Recorder {
            tx,
            dropped: Arc::new(AtomicU64::new(0)),
            thread,
        })
    }

    /// A tap into this log.
    pub fn tap(&self) -> Tap {
        Tap {
            tx: Some(self.tx.clone()),
            dropped: self.dropped.clone(),
        }
    }

    /// Writes what is queued, then the summary and indexes, and returns the sink. Taps used
    /// afterwards record nothing (and count as dropped).
    pub fn finish(self) -> Result<(W, Recorded), LogError> {
        // A blocking send: the stop comes after everything queued before it.
        let _ = self.tx.send(Entry::Stop);
        let (w, counts) = self
            .thread
            .join()
            .map_err(|_| LogError::BadRecord("recorder thread (it panicked)"))??;
        Ok((
            w,
            Recorded {
                counts,
                dropped: self.dropped.load(Ordering::Relaxed),
            },
        ))
    }
}

/// A recorder on a file.
pub type FileRecorder = Recorder<BufWriter<File>>;

/// Where a run's log goes: `explicit`, else `logs/PROGRAM-DATE-TIME.mcap`; none with `off`.
pub fn log_path(program: &str, explicit: Option<&Path>, off: bool) -> Option<PathBuf> {
    if off {
        return None;
    }
    Some(explicit.map_or_else(
        || {
            super::default_path(
                program,
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_secs()),
            )
        },
        Path::to_path_buf,
    ))
}

/// Why a log file could not be started.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum OpenError {
    /// The directory cannot be created.
    #[error("cannot create the log directory {dir}: {error}")]
    Dir {
        /// The directory.
        dir: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// The file cannot be created.
    #[error("cannot create the flight log {path}: {error}")]
    File {
        /// The file.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// The MCAP header cannot be written.
    #[error("cannot start the flight log {path}: {error}")]
    Log {
        /// The file.
        path: PathBuf,
        /// Why.
        error: LogError,
    },
}

/// Creates the log file (and its directory) with the run's program, command line and version
/// as metadata, plus `extra` (a lab file, a configuration).
pub fn open_file(
    path: &Path,
    program: &str,
    extra: &[(&str, String)],
) -> Result<FlightLog<BufWriter<File>>, OpenError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|error| OpenError::Dir {
            dir: dir.to_path_buf(),
            error,
        })?;
    }
    let f = File::create(path).map_err(|error| OpenError::File {
        path: path.to_path_buf(),
        error,
    })?;
    let args: Vec<String> = std::env::args().collect();
    let mut meta = vec![
        ("program", program.to_string()),
        ("command_line", args.join(" ")),
        ("adis_version", env!("CARGO_PKG_VERSION").to_string()),
    ];
    meta.extend(extra.iter().cloned());
    FlightLog::new(BufWriter::new(f), &meta).map_err(|error| OpenError::Log {
        path: path.to_path_buf(),
        error,
    })
}

/// Starts a recorder on a new log file (see [`open_file`]).
pub fn record_to_file(
    path: &Path,
    program: &str,
    extra: &[(&str, String)],
) -> Result<FileRecorder, OpenError> {
    let log = open_file(path, program, extra)?;
    Recorder::start(log).map_err(|error| OpenError::File {
        path: path.to_path_buf(),
        error,
    })
}

/// One line saying where a finished log is and what it holds.
pub fn describe(path: &Path, r: &Recorded) -> String {
    let total: u64 = r.counts.values().sum();
    let mut s = format!(
        "flight log: {} ({total} messages: {})",
        path.display(),
        r.counts
            .iter()
            .map(|(t, n)| format!("{t} {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    if r.dropped > 0 {
        s.push_str(&format!(
            "; {} messages dropped: the disk did not keep up",
            r.dropped
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use navdata::link::{self, Kind};
    use std::io::Cursor;

    fn header(kind: Kind, seq: u64) -> Header {
        Header::new(kind, 3, 0x8000, 1, 1, seq)
    }

    #[test]
    fn taps_from_threads_reach_the_log_in_order_per_thread() {
        let log = FlightLog::new(Cursor::new(Vec::new()), &[]).unwrap();
        let rec = Recorder::start(log).unwrap();
        let mut threads = Vec::new();
        for k in 0..4u32 {
            let tap = rec.tap();
            threads.push(std::thread::spawn(move || {
                for i in 0..200u32 {
                    let c = Message::Command(link::Command {
                        id: k * 1000 + i,
                        action: link::Action::Takeoff,
                    });
                    tap.link(&header(Kind::Command, u64::from(k * 1000 + i)), &c);
                }
            }));
        }
        for t in threads {
            t.join().unwrap();
        }
        rec.tap().value(
            "/truth/drone-1",
            &crate::schema::GROUND_TRUTH,
            serde_json::json!({"drone_id": 1, "position_world_m": [0.0, 0.0, 1.0]}),
        );
        let (w, r) = rec.finish().unwrap();
        assert_eq!(r.dropped, 0);
        assert_eq!(r.counts["/commands"], 800);
        assert_eq!(r.counts["/truth/drone-1"], 1);
        let msgs = crate::read(&w.into_inner()).unwrap();
        assert_eq!(msgs.len(), 801);
        for k in 0..4u64 {
            let ids: Vec<u64> = msgs
                .iter()
                .filter_map(|m| m.value["id"].as_u64())
                .filter(|id| id / 1000 == k)
                .collect();
            assert_eq!(ids.len(), 200);
            assert!(ids.windows(2).all(|w| w[0] < w[1]), "thread {k} reordered");
        }
    }

    #[test]
    fn a_tap_after_finish_or_without_a_log_records_nothing_and_never_blocks() {
        let none = Tap::none();
        assert!(!none.is_recording());
        none.link(
            &header(Kind::Command, 1),
            &Message::Command(link::Command {
                id: 1,
                action: link::Action::Land,
            }),
        );
        let rec = Recorder::start(FlightLog::new(Cursor::new(Vec::new()), &[]).unwrap()).unwrap();
        let tap = rec.tap();
        let (_, r) = rec.finish().unwrap();
        assert!(r.counts.is_empty());
        tap.value("/x", &crate::schema::GROUND_TRUTH, serde_json::json!({}));
        assert_eq!(tap.dropped.load(Ordering::Relaxed), 1);
    }
}
