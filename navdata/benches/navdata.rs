//! Criterion benchmarks of the navdata and AT codecs (issue 2).
//!
//! Run with `bash bench/run.sh`, which also runs npm ar-drone's `parseNavdata` on the same
//! packets and prints both side by side. Figures: `target/criterion/<group>/<name>/new/`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;

#[path = "../tests/common/mixed_commands.rs"]
mod mixed;
use mixed::mixed_commands;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use navdata::at::{self, AtCommand, Batch, Command, Pcmd, RefFlags, Sequencer};
use navdata::packet::NavdataView;
use navdata::{NavOption, Navdata};

/// A full navdata packet from a firmware 2.x drone: every option, tags 0..=27.
const FULL: &[u8] = include_bytes!("../tests/fixtures/navdata-full-fw2.bin");

/// What ar-drone's `parseNavdata` does, in ADIS: validate the packet (header, sizes, checksum)
/// and decode every option into its typed struct, every field read.
fn decode_all(bytes: &[u8]) -> usize {
    let nav = Navdata::parse(bytes).expect("parses");
    let mut n = 0;
    for o in nav.options() {
        black_box(&o);
        n += 1;
    }
    n
}

/// The full capture with only the options `keep` accepts, re-emitted with its checksum.
///
/// `examples/make_demo_packet.rs` writes the same bytes for the ar-drone comparison.
fn packet_with(keep: impl Fn(&NavOption<'_>) -> bool) -> Vec<u8> {
    let nav = Navdata::parse(FULL).expect("full capture parses");
    let mut nav = nav.to_builder();
    nav.options.retain(|o| keep(o));
    let mut out = vec![0u8; nav.buffer_len()];
    let n = nav.emit(&mut out).expect("packet emits");
    out.truncate(n);
    out
}

/// The demo-mode packet (`general:navdata_demo = TRUE` with the default
/// `general:navdata_options`: Demo and VisionDetect, tags 0 and 16): 500 bytes.
fn demo_packet() -> Vec<u8> {
    packet_with(|o| matches!(o, NavOption::Demo(_) | NavOption::VisionDetect(_)))
}

/// The full capture without tag 27 (1904 bytes): npm ar-drone 0.3.3 reads tag 27 as its
/// 216-byte GPS layout and throws on the capture's 12-byte ZIMMU_3000 option, so this is the
/// largest packet of the capture it parses to the end.
fn full_no27_packet() -> Vec<u8> {
    packet_with(|o| o.tag() != 27)
}

/// One 30 Hz control tick: keep flying, move, feed the watchdog.
fn tick_commands() -> [Command<'static>; 3] {
    [
        Command::Ref(RefFlags::TAKEOFF),
        Command::Pcmd(Pcmd::progressive(0.1, -0.25, 0.05, 0.3)),
        Command::Comwdg,
    ]
}

fn encode(batch: &mut Batch, commands: &[Command<'_>]) -> usize {
    batch.clear();
    let mut seq = Sequencer::new();
    for c in commands {
        batch.push_next(&mut seq, *c).expect("fits in a datagram");
    }
    batch.len()
}

fn bench_decode(c: &mut Criterion) {
    let demo = demo_packet();
    let full_no27 = full_no27_packet();
    let mut g = c.benchmark_group("decode");

    g.throughput(Throughput::Bytes(FULL.len() as u64));
    g.bench_function("full_1916", |b| b.iter(|| decode_all(black_box(FULL))));
    g.bench_function("full_view_only", |b| {
        b.iter(|| NavdataView::new_checked(black_box(FULL)).expect("valid"))
    });

    g.throughput(Throughput::Bytes(full_no27.len() as u64));
    g.bench_function("full_no27", |b| {
        b.iter(|| decode_all(black_box(&full_no27)))
    });

    g.throughput(Throughput::Bytes(demo.len() as u64));
    g.bench_function("demo_packet", |b| b.iter(|| decode_all(black_box(&demo))));

    let mut batch = Batch::new();
    encode(&mut batch, &mixed_commands());
    let bytes = batch.as_bytes().to_vec();
    g.throughput(Throughput::Bytes(bytes.len() as u64));
    g.bench_function("at_batch_20", |b| {
        b.iter(|| {
            let mut n = 0usize;
            for cmd in at::parse(black_box(&bytes)) {
                let cmd: AtCommand<'_> = cmd.expect("parses");
                n += black_box(cmd).seq as usize;
            }
            n
        })
    });
    g.finish();
}

fn bench_encode(c: &mut Criterion) {
    let mut g = c.benchmark_group("encode");
    let mut batch = Batch::new();
    let tick = tick_commands();
    let mixed = mixed_commands();
    g.bench_function("at_batch", |b| {
        b.iter(|| encode(&mut batch, black_box(&tick)))
    });
    g.bench_function("at_batch_20", |b| {
        b.iter(|| encode(&mut batch, black_box(&mixed)))
    });
    g.finish();
}

fn bench_emit(c: &mut Criterion) {
    let nav = Navdata::parse(FULL).expect("parses");
    let mut out = vec![0u8; nav.buffer_len()];
    let mut g = c.benchmark_group("emit");
    g.throughput(Throughput::Bytes(FULL.len() as u64));
    g.bench_function("full_1916", |b| {
        b.iter(|| black_box(&nav).emit(black_box(&mut out)).expect("emits"))
    });
    g.finish();
}

criterion_group!(benches, bench_decode, bench_encode, bench_emit);
criterion_main!(benches);
