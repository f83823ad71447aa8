//! The video socket of a simulated drone (TCP 5555): accepts at most
//! [`MAX_VIDEO_CLIENTS`](super::video::MAX_VIDEO_CLIENTS) connections and streams
//! [`VideoCore`]'s frames to each on the simulation's clock. A frame is rendered and encoded only
//! while a client is connected, on the blocking pool (the drone's task keeps its timing); each
//! client has its own writer and a queue of
//! [`CLIENT_QUEUE_FRAMES`](super::video::CLIENT_QUEUE_FRAMES): a frame that finds it full is
//! dropped for that client, so a slow reader sees fewer frames, never older ones.

use super::drone::Truth;
use super::net::Clock;
use super::video::{DelayLine, VideoCore, VideoMode, CLIENT_QUEUE_FRAMES, MAX_VIDEO_CLIENTS};
use std::net::SocketAddr;
use std::sync::Arc;
use tokio::io::AsyncWriteExt;
use tokio::net::TcpListener;
use tokio::sync::{mpsc, watch};

/// What the camera sees and how the stream is configured, published by the drone's task.
#[derive(Debug, Clone, Copy)]
pub struct VideoInput {
    /// The drone's true state.
    pub truth: Truth,
    /// `video:video_codec` and `video:codec_fps` as configured now.
    pub mode: VideoMode,
    /// From a frame's capture to its sending, µs (the profile's video delay).
    pub delay_us: u64,
}

struct Client {
    from: SocketAddr,
    tx: mpsc::Sender<Arc<Vec<u8>>>,
    task: tokio::task::JoinHandle<u64>,
    dropped: u64,
}

/// Serves `listener` until `stop` turns true. `log` gets a line per connection and its end.
pub async fn serve(
    listener: TcpListener,
    clock: Clock,
    input: watch::Receiver<VideoInput>,
    mut stop: watch::Receiver<bool>,
    log: Arc<dyn Fn(String) + Send + Sync>,
    tag: String,
) {
    let mut core = Some(VideoCore::new());
    let mut clients: Vec<Client> = Vec::new();
    let mut failed = false;
    let mut line: DelayLine<Arc<Vec<u8>>> = DelayLine::new(input.borrow().delay_us);
    loop {
        // Frames whose delay is over go to every client.
        while let Some(f) = line.pop_due(clock.now_us()) {
            for c in &mut clients {
                if c.tx.try_send(Arc::clone(&f)).is_err() {
                    c.dropped += 1;
                }
            }
        }
        let release = line
            .next_release_us()
            .map(|t| clock.instant_of(t.max(clock.now_us())));
        for c in clients.iter().filter(|c| c.tx.is_closed()) {
            log(format!(
                "[{tag}] video client {} gone ({} frames dropped for it)",
                c.from, c.dropped
            ));
        }
        clients.retain(|c| !c.tx.is_closed());
        let due = core.as_ref().map_or(0, VideoCore::next_frame_us);
        let wake = clock.instant_of(due.max(clock.now_us()));
        tokio::select! {
            _ = stop.changed() => {
                if *stop.borrow() { break; }
            }
            r = listener.accept() => {
                let Ok((mut s, from)) = r else { continue };
                if clients.len() >= MAX_VIDEO_CLIENTS {
                    log(format!("[{tag}] video connection from {from} refused: {MAX_VIDEO_CLIENTS} clients already"));
                    let _ = s.shutdown().await;
                    continue;
                }
                log(format!("[{tag}] video connection from {from}"));
                let (tx, mut rx) = mpsc::channel::<Arc<Vec<u8>>>(CLIENT_QUEUE_FRAMES);
                let task = tokio::spawn(async move {
                    let mut sent = 0u64;
                    while let Some(f) = rx.recv().await {
                        if s.write_all(&f).await.is_err() {
                            break;
                        }
                        sent += 1;
                    }
                    sent
                });
                clients.push(Client { from, tx, task, dropped: 0 });
            }
            _ = async { if let Some(r) = release { tokio::time::sleep_until(r).await } }, if release.is_some() => {}
            _ = tokio::time::sleep_until(wake), if !clients.is_empty() => {
                let now = clock.now_us();
                let inp = *input.borrow();
                let Some(mut c) = core.take() else { break };
                let Ok((c, frame)) = tokio::task::spawn_blocking(move || {
                    let f = c.poll(now, &inp.truth, inp.mode);
                    (c, f)
                })
                .await else { break };
                core = Some(c);
                match frame {
                    Some(Ok(f)) => line.push(now, Arc::new(f)),
                    Some(Err(e)) if !failed => {
                        failed = true;
                        log(format!("[{tag}] video frame not produced: {e}"));
                    }
                    _ => {}
                }
            }
        }
    }
    for c in clients {
        c.task.abort();
    }
}
