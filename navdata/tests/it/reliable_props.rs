//! Property tests of reliable commands (`navdata::reliable`): a [`CommandSender`] and a
//! receiver with a [`Deduplicator`], joined by a simulated link that loses, duplicates and
//! delays datagrams each way as a seeded random schedule says. Whatever the schedule:
//!
//! - no command is applied twice, and a command reported acknowledged was applied exactly once,
//!   with the acknowledged result;
//! - every submitted command ends, acknowledged or timed out, by its deadline (nothing hangs);
//! - while the link delivers anything at all, emergencies go out first and in their burst.
#![allow(clippy::unwrap_used, clippy::indexing_slicing, clippy::panic)]

use navdata::link::{AckResult, Action, Command, CommandAck, RejectReason};
use navdata::reliable::{CommandSender, Deduplicator, Poll, RetryPolicy};
use proptest::prelude::*;
use std::collections::{BTreeMap, HashMap};

/// A tiny deterministic generator for the link's fate of each datagram.
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn action(k: u8) -> Action {
    match k % 6 {
        0 => Action::Takeoff,
        1 => Action::Land,
        2 => Action::Emergency,
        3 => Action::SetSetpoint {
            position_world_m: [f32::from(k), 0.0, 1.0],
            yaw_rad: 0.0,
        },
        4 => Action::SetParam {
            name: "kp".try_into().unwrap(),
            value: f32::from(k),
        },
        _ => Action::StopController,
    }
}

#[derive(Debug, Default)]
struct Outcome {
    acked: BTreeMap<u32, AckResult>,
    timed_out: Vec<u32>,
    applied: HashMap<u32, (u32, AckResult)>,
    end_us: HashMap<u32, u64>,
}

/// Runs `actions` (submitted at the given times) through a link losing `loss` each way,
/// duplicating `dup` of the delivered datagrams and delaying each by 0..`max_delay_us`.
fn simulate(
    actions: &[(u64, u8)],
    loss: f64,
    dup: f64,
    max_delay_us: u64,
    seed: u64,
    policy: RetryPolicy,
) -> Outcome {
    let mut rng = Lcg(seed);
    let mut tx = CommandSender::<16>::new(policy);
    let mut rx = Deduplicator::<64>::new();
    let mut out = Outcome::default();
    // (delivery time, to the receiver?, command or ack)
    let mut wire: Vec<(u64, Option<Command>, Option<CommandAck>)> = Vec::new();
    let mut submitted = 0;
    let mut t = 0u64;
    let horizon = actions.iter().map(|a| a.0).max().unwrap_or(0) + 10_000_000;
    while t <= horizon {
        while submitted < actions.len() && actions[submitted].0 <= t {
            let id = submitted as u32 + 1;
            tx.submit(
                t,
                Command {
                    id,
                    action: action(actions[submitted].1),
                },
            )
            .unwrap();
            submitted += 1;
        }
        let mut burst = Vec::new();
        while let Some(p) = tx.poll(t) {
            match p {
                Poll::Send(c) => {
                    burst.push(c.id);
                    if rng.next() >= loss {
                        let copies = if rng.next() < dup { 2 } else { 1 };
                        for _ in 0..copies {
                            let d = (rng.next() * max_delay_us as f64) as u64;
                            wire.push((t + d, Some(c.clone()), None));
                        }
                    }
                }
                Poll::TimedOut { id, .. } => {
                    out.timed_out.push(id);
                    out.end_us.insert(id, t);
                }
            }
        }
        // Emergencies first, in one run at the start of a burst.
        let first_other = burst
            .iter()
            .position(|id| action(actions[*id as usize - 1].1) != Action::Emergency);
        if let Some(i) = first_other {
            assert!(
                burst[i..]
                    .iter()
                    .all(|id| action(actions[*id as usize - 1].1) != Action::Emergency),
                "an emergency after another command in one poll: {burst:?}"
            );
        }
        let (due, later): (Vec<_>, Vec<_>) = wire.drain(..).partition(|w| w.0 <= t);
        wire = later;
        for (_, c, a) in due {
            if let Some(c) = c {
                // The receiver: a distinct result per command, so a wrong one would show.
                let result = if c.id % 3 == 0 {
                    AckResult::Rejected(RejectReason::Busy)
                } else {
                    AckResult::Ok
                };
                let r = rx.apply(0x8000, 1, c.id, || {
                    let e = out.applied.entry(c.id).or_insert((0, result));
                    e.0 += 1;
                    result
                });
                assert_eq!(r, result);
                if rng.next() >= loss {
                    let d = (rng.next() * max_delay_us as f64) as u64;
                    wire.push((
                        t + d,
                        None,
                        Some(CommandAck {
                            id: c.id,
                            result: r,
                        }),
                    ));
                }
            }
            if let Some(a) = a {
                if let Some(done) = tx.on_ack(t, &a) {
                    assert!(out.acked.insert(done.id, done.result).is_none());
                    out.end_us.insert(done.id, t);
                }
            }
        }
        t += 1_000;
    }
    out
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn applied_at_most_once_and_acked_means_applied(
        actions in proptest::collection::vec((0u64..3_000_000, any::<u8>()), 1..14),
        loss in 0.0f64..0.9,
        dup in 0.0f64..0.5,
        max_delay_us in 0u64..200_000,
        seed in any::<u64>(),
    ) {
        let mut actions = actions;
        actions.sort_by_key(|a| a.0);
        let policy = RetryPolicy::default();
        let o = simulate(&actions, loss, dup, max_delay_us, seed, policy);
        for (id, (n, _)) in &o.applied {
            prop_assert_eq!(*n, 1, "command {} applied {} times", id, n);
        }
        for (id, r) in &o.acked {
            let applied = o.applied.get(id);
            prop_assert!(applied.is_some(), "command {} acked but never applied", id);
            prop_assert_eq!(applied.unwrap().1, *r);
        }
        // Every command ended, acked or timed out, by its deadline.
        for (i, (at, k)) in actions.iter().enumerate() {
            let id = i as u32 + 1;
            let acked = o.acked.contains_key(&id);
            let timed = o.timed_out.contains(&id);
            prop_assert!(acked ^ timed, "command {} acked {} timed out {}", id, acked, timed);
            let limit = if action(*k) == Action::Emergency {
                policy.emergency_deadline_us
            } else {
                policy.deadline_us
            };
            prop_assert!(o.end_us[&id] <= at + limit + 1_000, "command {} ended late", id);
        }
    }

    /// On a link that loses 20 % each way with delays below the first retry, every command is
    /// acknowledged (the chance of one failing its 16 attempts is 0.36^16 = 8e-8).
    #[test]
    fn moderate_loss_loses_no_command(
        actions in proptest::collection::vec((0u64..2_000_000, 0u8..6), 1..10),
        seed in any::<u64>(),
    ) {
        let mut actions: Vec<(u64, u8)> = actions
            .into_iter()
            .filter(|a| action(a.1) != Action::Emergency)
            .collect();
        actions.sort_by_key(|a| a.0);
        let o = simulate(&actions, 0.2, 0.1, 20_000, seed, RetryPolicy::default());
        prop_assert_eq!(o.timed_out.len(), 0, "timed out: {:?}", o.timed_out);
        prop_assert_eq!(o.acked.len(), actions.len());
    }
}

#[test]
fn a_lost_link_times_out_and_an_emergency_still_sends_its_burst() {
    let actions = [(0, 0u8), (0, 2)];
    let o = simulate(&actions, 1.0, 0.0, 0, 1, RetryPolicy::default());
    assert_eq!(o.timed_out.len(), 2);
    assert!(o.applied.is_empty() && o.acked.is_empty());
    assert_eq!(o.end_us[&2], 1_000_000);
    assert_eq!(o.end_us[&1], 5_000_000);
}
