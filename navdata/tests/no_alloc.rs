//! The codecs never touch the heap: a counting `#[global_allocator]` wraps `System`, and the
//! calls below must leave its counter unchanged.
//!
//! Measured: `Navdata::parse` of the full 1916-byte capture, `Navdata::emit` of it,
//! `NavdataView::new_checked`, encoding 20 mixed AT commands into a `Batch`, and `at::parse` of
//! that batch. Only the calls themselves are measured (libtest allocates around them), in one
//! test function so no other test runs concurrently, and every round is repeated.
//!
//! `impl GlobalAlloc` needs `unsafe impl`: the workspace denies `unsafe_code` (the library
//! itself forbids it at its root), and this file allows it for the allocator module alone.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

#[path = "common/mixed_commands.rs"]
mod mixed;
use mixed::mixed_commands;
use std::hint::black_box;

use navdata::at::{self, Batch, Sequencer};
use navdata::packet::{NavdataView, MAX_PACKET_LEN};
use navdata::Navdata;

const FULL: &[u8] = include_bytes!("fixtures/navdata-full-fw2.bin");

#[allow(unsafe_code)]
mod counting {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    /// `System`, counting every allocation (alloc, alloc_zeroed, realloc) of the thread that
    /// asks: the test harness's own threads (output capture, timers) allocate at any moment,
    /// and a process-wide count made this test fail now and then on a loaded machine.
    pub struct Counting;

    thread_local! {
        // `const`-initialised, no destructor: touching it never allocates.
        static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
    }

    fn count() {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
    }

    // SAFETY: every call is forwarded unchanged to `System`; the counter is thread-local.
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            count();
            // SAFETY: the caller upholds `GlobalAlloc::alloc`'s contract, passed on as is.
            unsafe { System.alloc(layout) }
        }

        unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
            count();
            // SAFETY: as `alloc`.
            unsafe { System.alloc_zeroed(layout) }
        }

        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            count();
            // SAFETY: `ptr` and `layout` come from this allocator, i.e. from `System`.
            unsafe { System.realloc(ptr, layout, new_size) }
        }

        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            // SAFETY: `ptr` and `layout` come from this allocator, i.e. from `System`.
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    #[global_allocator]
    static GLOBAL: Counting = Counting;

    /// Allocations made by this thread so far.
    pub fn allocations() -> usize {
        ALLOCATIONS.try_with(Cell::get).unwrap_or(0)
    }
}

use counting::allocations;

/// Runs `f` and returns its result with the number of allocations it made.
fn measure<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let before = allocations();
    let r = black_box(f());
    let after = allocations();
    (r, after - before)
}

#[test]
fn codecs_do_not_allocate() {
    // The counter works: a Vec allocates.
    let (v, n) = measure(|| vec![1u8; 64]);
    assert!(n >= 1, "the counting allocator sees allocations");
    drop(v);

    let commands = mixed_commands();
    let mut out = [0u8; MAX_PACKET_LEN];
    let mut batch = Batch::new();

    for round in 0..10 {
        let (view, n) = measure(|| NavdataView::new_checked(black_box(FULL)));
        assert_eq!(
            n, 0,
            "round {round}: NavdataView::new_checked allocated {n} times"
        );
        assert_eq!(view.unwrap().as_bytes().len(), FULL.len());

        let (nav, n) = measure(|| Navdata::parse(black_box(FULL)));
        assert_eq!(n, 0, "round {round}: Navdata::parse allocated {n} times");
        let nav = nav.unwrap();
        assert_eq!(nav.len(), 28);
        let (typed, n) = measure(|| {
            nav.options()
                .filter(|o| !matches!(o, navdata::NavOption::Raw(_)))
                .count()
        });
        assert_eq!(
            n, 0,
            "round {round}: decoding every option allocated {n} times"
        );
        assert_eq!(typed, 28);

        let (written, n) = measure(|| nav.emit(black_box(&mut out)));
        assert_eq!(n, 0, "round {round}: Navdata::emit allocated {n} times");
        assert_eq!(&out[..written.unwrap()], FULL);

        let (pushed, n) = measure(|| {
            batch.clear();
            let mut seq = Sequencer::new();
            commands
                .iter()
                .try_for_each(|c| batch.push_next(&mut seq, *c).map(drop))
        });
        assert_eq!(n, 0, "round {round}: AT batch encode allocated {n} times");
        pushed.unwrap();
        assert_eq!(batch.count(), 20);

        let ((parsed, ok, seq_sum), n) = measure(|| {
            let (mut parsed, mut ok, mut seq_sum) = (0usize, true, 0u64);
            for cmd in at::parse(black_box(batch.as_bytes())) {
                parsed += 1;
                match cmd {
                    Ok(c) => seq_sum += u64::from(black_box(c).seq),
                    Err(_) => ok = false,
                }
            }
            (parsed, ok, seq_sum)
        });
        assert_eq!(n, 0, "round {round}: at::parse allocated {n} times");
        assert!(ok, "round {round}: the batch parses back");
        assert_eq!((parsed, seq_sum), (20, (1..=20).sum::<u64>()));
    }
}
