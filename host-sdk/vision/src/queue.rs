//! The bounded queue from capture threads to their consumer (the localization server, a
//! camera node), with the two policies a camera needs:
//!
//! - **replayed recordings wait** ([`CaptureSender::send_wait`]): the queue is full, the
//!   capture thread blocks until the consumer takes an event (backpressure), so a replay as
//!   fast as possible loses no frame and the queue never grows;
//! - **live cameras drop their oldest frame** ([`CaptureSender::send_latest`]): a live camera
//!   cannot wait (the device goes on capturing), so when the queue is full the oldest queued
//!   frame of the same camera (else the oldest frame of any camera) is dropped and counted per
//!   camera ([`CaptureReceiver::dropped`]); the consumer works on the freshest frames.
//!
//! `Failed` and `Ended` events are never dropped for a frame (a full queue drops a frame to
//! make room for them; `Ended` comes once per camera, so at most that many beyond capacity).

use super::live::CaptureEvent;
use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

struct State {
    events: VecDeque<CaptureEvent>,
    capacity: usize,
    senders: usize,
    receiver_gone: bool,
    dropped: Vec<u64>,
}

struct Shared {
    state: Mutex<State>,
    space: Condvar,
    ready: Condvar,
    wake: Box<dyn Fn() + Send + Sync>,
}

impl std::fmt::Debug for Shared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CaptureQueue").finish_non_exhaustive()
    }
}

/// The capture threads' end of the queue (clone one per thread).
#[derive(Debug)]
pub struct CaptureSender(Arc<Shared>);

/// The consumer's end.
#[derive(Debug)]
pub struct CaptureReceiver(Arc<Shared>);

/// What [`CaptureReceiver::try_recv`] found.
#[derive(Debug)]
pub enum TryRecv {
    /// The oldest event.
    Event(CaptureEvent),
    /// Nothing now.
    Empty,
    /// Nothing, and every sender is gone.
    Closed,
}

/// A queue of at most `capacity` events (at least 1); `wake` is called after every event put
/// in and when the last sender goes (an async consumer's notifier; `|| {}` for none).
pub fn capture_queue(
    capacity: usize,
    wake: impl Fn() + Send + Sync + 'static,
) -> (CaptureSender, CaptureReceiver) {
    let shared = Arc::new(Shared {
        state: Mutex::new(State {
            events: VecDeque::with_capacity(capacity.max(1)),
            capacity: capacity.max(1),
            senders: 1,
            receiver_gone: false,
            dropped: Vec::new(),
        }),
        space: Condvar::new(),
        ready: Condvar::new(),
        wake: Box::new(wake),
    });
    (CaptureSender(shared.clone()), CaptureReceiver(shared))
}

fn event_camera(e: &CaptureEvent) -> usize {
    match e {
        CaptureEvent::Frame(f) => f.camera,
        CaptureEvent::Failed { camera, .. } | CaptureEvent::Ended { camera } => *camera,
    }
}

impl Clone for CaptureSender {
    fn clone(&self) -> Self {
        if let Ok(mut s) = self.0.state.lock() {
            s.senders += 1;
        }
        CaptureSender(self.0.clone())
    }
}

impl Drop for CaptureSender {
    fn drop(&mut self) {
        if let Ok(mut s) = self.0.state.lock() {
            s.senders = s.senders.saturating_sub(1);
        }
        self.0.ready.notify_all();
        (self.0.wake)();
    }
}

impl Drop for CaptureReceiver {
    fn drop(&mut self) {
        if let Ok(mut s) = self.0.state.lock() {
            s.receiver_gone = true;
            s.events.clear();
        }
        self.0.space.notify_all();
    }
}

impl CaptureSender {
    fn pushed(&self) {
        self.0.ready.notify_one();
        (self.0.wake)();
    }

    /// Puts `ev` in, waiting while the queue is full (replayed recordings: backpressure).
    /// False when the consumer is gone (the capture thread should stop).
    pub fn send_wait(&self, ev: CaptureEvent) -> bool {
        let Ok(mut s) = self.0.state.lock() else {
            return false;
        };
        loop {
            if s.receiver_gone {
                return false;
            }
            if s.events.len() < s.capacity {
                s.events.push_back(ev);
                drop(s);
                self.pushed();
                return true;
            }
            s = match self.0.space.wait_timeout(s, Duration::from_millis(100)) {
                Ok((g, _)) => g,
                Err(_) => return false,
            };
        }
    }

    /// Puts `ev` in without waiting (live cameras): when the queue is full, the oldest frame
    /// of the same camera (else of any camera) is dropped and counted. False when the
    /// consumer is gone.
    pub fn send_latest(&self, ev: CaptureEvent) -> bool {
        let Ok(mut s) = self.0.state.lock() else {
            return false;
        };
        if s.receiver_gone {
            return false;
        }
        if s.events.len() >= s.capacity {
            let cam = event_camera(&ev);
            let victim = s
                .events
                .iter()
                .position(|e| matches!(e, CaptureEvent::Frame(f) if f.camera == cam))
                .or_else(|| {
                    s.events
                        .iter()
                        .position(|e| matches!(e, CaptureEvent::Frame(_)))
                })
                .or_else(|| {
                    s.events
                        .iter()
                        .position(|e| matches!(e, CaptureEvent::Failed { .. }))
                });
            if let Some(i) = victim {
                if let Some(old) = s.events.remove(i) {
                    let c = event_camera(&old);
                    if s.dropped.len() <= c {
                        s.dropped.resize(c + 1, 0);
                    }
                    if let Some(d) = s.dropped.get_mut(c) {
                        *d += 1;
                    }
                }
            } else if matches!(ev, CaptureEvent::Frame(_)) {
                // Full of `Ended` events (beyond capacity only with more cameras than room):
                // the new frame is the one dropped.
                let c = cam;
                if s.dropped.len() <= c {
                    s.dropped.resize(c + 1, 0);
                }
                if let Some(d) = s.dropped.get_mut(c) {
                    *d += 1;
                }
                return true;
            }
        }
        s.events.push_back(ev);
        drop(s);
        self.pushed();
        true
    }
}

impl CaptureReceiver {
    /// The oldest event, without waiting.
    pub fn try_recv(&self) -> TryRecv {
        let Ok(mut s) = self.0.state.lock() else {
            return TryRecv::Closed;
        };
        match s.events.pop_front() {
            Some(e) => {
                drop(s);
                self.0.space.notify_one();
                TryRecv::Event(e)
            }
            None if s.senders == 0 => TryRecv::Closed,
            None => TryRecv::Empty,
        }
    }

    /// The oldest event, waiting up to `timeout` for one (`Empty` only once it has passed).
    pub fn recv_timeout(&self, timeout: Duration) -> TryRecv {
        let Ok(mut s) = self.0.state.lock() else {
            return TryRecv::Closed;
        };
        let deadline = std::time::Instant::now() + timeout;
        while s.events.is_empty() && s.senders > 0 {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                break;
            }
            s = match self.0.ready.wait_timeout(s, left) {
                Ok((g, _)) => g,
                Err(_) => return TryRecv::Closed,
            };
        }
        match s.events.pop_front() {
            Some(e) => {
                drop(s);
                self.0.space.notify_one();
                TryRecv::Event(e)
            }
            None if s.senders == 0 => TryRecv::Closed,
            None => TryRecv::Empty,
        }
    }

    /// Frames dropped so far per camera index (live cameras behind a slow consumer).
    pub fn dropped(&self) -> Vec<u64> {
        self.0
            .state
            .lock()
            .map(|s| s.dropped.clone())
            .unwrap_or_default()
    }

    /// Events waiting now.
    pub fn len(&self) -> usize {
        self.0.state.lock().map_or(0, |s| s.events.len())
    }

    /// Whether none wait.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The capacity.
    pub fn capacity(&self) -> usize {
        self.0.state.lock().map_or(0, |s| s.capacity)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::live::CapturedFrame;
    use crate::stamp::CaptureStamp;
    use std::time::Instant;

    fn frame(camera: usize, index: u64) -> CaptureEvent {
        CaptureEvent::Frame(CapturedFrame {
            camera,
            frame_seq: index,
            frame_index: index,
            stamp: CaptureStamp::Arrival,
            captured: Instant::now(),
            detect_us: 0,
            detections: Vec::new(),
            frame: None,
            depth: None,
        })
    }

    fn index(e: &CaptureEvent) -> (usize, u64) {
        match e {
            CaptureEvent::Frame(f) => (f.camera, f.frame_index),
            other => (event_camera(other), u64::MAX),
        }
    }

    #[test]
    fn live_frames_drop_the_oldest_of_their_camera_and_count_it() {
        let (tx, rx) = capture_queue(3, || {});
        assert!(tx.send_latest(frame(0, 0)));
        assert!(tx.send_latest(frame(1, 0)));
        assert!(tx.send_latest(frame(0, 1)));
        // Full: camera 0's oldest frame goes, camera 1's stays.
        assert!(tx.send_latest(frame(0, 2)));
        assert_eq!(rx.dropped(), vec![1]);
        // An `Ended` is never lost: camera 1's oldest frame makes room for it.
        assert!(tx.send_latest(CaptureEvent::Ended { camera: 1 }));
        assert_eq!(rx.len(), 3);
        assert_eq!(rx.dropped(), vec![1, 1]);
        let mut got = Vec::new();
        while let TryRecv::Event(e) = rx.try_recv() {
            got.push(index(&e));
        }
        assert_eq!(got, vec![(0, 1), (0, 2), (1, u64::MAX)]);
        drop(tx);
        assert!(matches!(rx.try_recv(), TryRecv::Closed));
    }

    #[test]
    fn replayed_frames_wait_for_room_and_none_is_lost() {
        let (tx, rx) = capture_queue(2, || {});
        let producer = std::thread::spawn(move || {
            for k in 0..200 {
                assert!(tx.send_wait(frame(0, k)));
            }
        });
        let mut got = Vec::new();
        let mut most = 0;
        loop {
            most = most.max(rx.len());
            match rx.recv_timeout(Duration::from_millis(50)) {
                TryRecv::Event(e) => got.push(index(&e).1),
                TryRecv::Empty => {}
                TryRecv::Closed => break,
            }
        }
        producer.join().unwrap();
        assert_eq!(got, (0..200).collect::<Vec<_>>());
        assert!(most <= 2, "the queue held {most}");
        assert!(rx.dropped().iter().all(|&d| d == 0));
    }

    #[test]
    fn a_waiting_sender_stops_when_the_consumer_goes() {
        let (tx, rx) = capture_queue(1, || {});
        assert!(tx.send_wait(frame(0, 0)));
        let h = std::thread::spawn(move || tx.send_wait(frame(0, 1)));
        std::thread::sleep(Duration::from_millis(20));
        drop(rx);
        assert!(!h.join().unwrap());
    }
}
