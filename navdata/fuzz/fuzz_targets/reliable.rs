//! Reliable commands (`navdata::reliable`) under any sequence of events: the bytes drive a
//! `CommandSender` and a `Deduplicator` (submit, poll at a later time, ack any id, deliver a
//! command twice). Nothing panics, the sender never holds more than its capacity nor reports an
//! ack for a command it does not hold, every pending command ends by its deadline, and a
//! (sender, id) in the receiver's window is applied once.
#![no_main]
use libfuzzer_sys::fuzz_target;
use navdata::link::{AckResult, Action, Command, CommandAck, RejectReason};
use navdata::reliable::{CommandSender, Deduplicator, Poll, RetryPolicy};

fuzz_target!(|data: &[u8]| {
    let mut tx = CommandSender::<4>::new(RetryPolicy::default());
    let mut rx = Deduplicator::<8>::new();
    let mut pending: [Option<(u32, u64, bool)>; 256] = [None; 256];
    let mut t = 0u64;
    let mut applied = [0u32; 256];
    for op in data.chunks(2) {
        let (a, b) = (op[0], op.get(1).copied().unwrap_or(0));
        match a % 4 {
            0 => {
                let emergency = b % 3 == 0;
                let action = if emergency {
                    Action::Emergency
                } else {
                    Action::Land
                };
                let ok = tx
                    .submit(
                        t,
                        Command {
                            id: u32::from(b),
                            action,
                        },
                    )
                    .is_ok();
                if ok {
                    assert!(pending[usize::from(b)].is_none());
                    pending[usize::from(b)] = Some((u32::from(b), t, emergency));
                }
            }
            1 => {
                t += u64::from(b) * 10_000;
                while let Some(p) = tx.poll(t) {
                    match p {
                        Poll::Send(c) => {
                            assert!(pending[c.id as usize].is_some());
                            let before = applied[c.id as usize];
                            let r = rx.apply(1, 1, c.id, || {
                                applied[c.id as usize] += 1;
                                AckResult::Ok
                            });
                            assert_eq!(r, AckResult::Ok);
                            assert!(applied[c.id as usize] <= before + 1);
                        }
                        Poll::TimedOut { id, .. } => {
                            let (_, at, emergency) = pending[id as usize].take().unwrap();
                            let limit = if emergency { 1_000_000 } else { 5_000_000 };
                            assert!(t >= at + limit);
                        }
                    }
                }
                // Nothing overdue is left behind.
                if let Some(w) = tx.next_wakeup() {
                    assert!(w > t);
                }
            }
            2 => {
                let r = if b & 1 == 0 {
                    AckResult::Ok
                } else {
                    AckResult::Rejected(RejectReason::Busy)
                };
                let done = tx.on_ack(
                    t,
                    &CommandAck {
                        id: u32::from(b),
                        result: r,
                    },
                );
                assert_eq!(done.is_some(), pending[usize::from(b)].is_some());
                if done.is_some() {
                    pending[usize::from(b)] = None;
                }
            }
            _ => {
                // A duplicate delivery of a recently applied id is answered, not applied.
                let id = u32::from(b);
                if rx.lookup(1, 1, id).is_some() {
                    let before = applied[usize::from(b)];
                    rx.apply(1, 1, id, || {
                        applied[usize::from(b)] += 1;
                        AckResult::Ok
                    });
                    assert_eq!(applied[usize::from(b)], before);
                }
            }
        }
        assert!(tx.pending() <= 4);
        assert_eq!(tx.pending(), pending.iter().flatten().count());
    }
});
