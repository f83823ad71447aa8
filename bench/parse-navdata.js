#!/usr/bin/env node
// Times npm ar-drone's parseNavdata on navdata packets, for the side-by-side comparison with
// ADIS's navdata crate that bench/run.sh prints.
//
//   node bench/parse-navdata.js [--time SECONDS] [--warmup SECONDS] [--json OUT.json] [NAME=FILE ...]
//
// Without NAME=FILE arguments it times the full fw2 capture (full_1916), and, when they exist,
// target/bench-demo-packet.bin (demo_packet) and target/bench-full-no27-packet.bin (full_no27),
// which `cargo run -p navdata --example make_demo_packet` writes.
//
// Method: each packet is read once into a Buffer; parseNavdata(buf) is called for --warmup
// seconds (JIT warm-up), then in batches for at least --time seconds, timed with
// process.hrtime.bigint(); ns/op = elapsed / calls, GC time included. A call that throws is
// timed too (try/catch in the loop) and reported as such: ar-drone 0.3.3 throws a RangeError on
// the full capture, whose tag 27 is 12 bytes but which it reads as a 216-byte GPS option.
//
// Prints one line per packet, e.g.
//   node ar-drone parseNavdata full_no27: 12345.6 ns/op
//   node ar-drone parseNavdata full_1916: 12345.6 ns/op [throws RangeError: ...]
'use strict';

const fs = require('fs');
const path = require('path');

const root = path.resolve(__dirname, '..');
const parseNavdata = require('ar-drone/lib/navdata/parseNavdata');
const arDroneVersion = require('ar-drone/package.json').version;

function usage(code) {
  const out = code === 0 ? process.stdout : process.stderr;
  out.write('usage: node bench/parse-navdata.js [--time S] [--warmup S] [--json OUT] [NAME=FILE ...]\n');
  process.exit(code);
}

function parseArgs(argv) {
  const opts = { time: 3, warmup: 1, json: null, packets: [] };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    const value = () => {
      if (i + 1 >= argv.length) usage(2);
      return argv[++i];
    };
    if (a === '--time') opts.time = Number(value());
    else if (a === '--warmup') opts.warmup = Number(value());
    else if (a === '--json') opts.json = value();
    else if (a === '-h' || a === '--help') usage(0);
    else if (a.includes('=') && !a.startsWith('-')) {
      const eq = a.indexOf('=');
      opts.packets.push({ name: a.slice(0, eq), file: path.resolve(a.slice(eq + 1)) });
    } else usage(2);
  }
  if (!(opts.time > 0) || !(opts.warmup >= 0)) usage(2);
  if (opts.packets.length === 0) {
    opts.packets.push({ name: 'full_1916', file: path.join(root, 'navdata/tests/fixtures/navdata-full-fw2.bin') });
    for (const [name, file] of [['demo_packet', 'bench-demo-packet.bin'], ['full_no27', 'bench-full-no27-packet.bin']]) {
      const p = path.join(root, 'target', file);
      if (fs.existsSync(p)) opts.packets.push({ name, file: p });
    }
  }
  return opts;
}

// Results flow into this sink so that the calls cannot be optimised away.
let sink = 0;

function once(buf) {
  try {
    const nav = parseNavdata(buf);
    sink = (sink + nav.sequenceNumber) | 0;
    return null;
  } catch (e) {
    sink = (sink + 1) | 0;
    return e;
  }
}

function timeFor(buf, seconds) {
  const budget = BigInt(Math.round(seconds * 1e9));
  let batch = 16;
  let calls = 0;
  const start = process.hrtime.bigint();
  let elapsed = 0n;
  while (elapsed < budget) {
    const t0 = process.hrtime.bigint();
    for (let i = 0; i < batch; i++) once(buf);
    const now = process.hrtime.bigint();
    calls += batch;
    elapsed = now - start;
    // Grow batches to about 10 ms, so that reading the clock stays out of the figure.
    if (now - t0 < 10000000n && batch < 1 << 20) batch *= 2;
  }
  return { calls, ns: Number(elapsed) };
}

function bench(packet, opts) {
  const buf = fs.readFileSync(packet.file);
  const err = once(buf);
  const outcome = err ? `throws ${err.name}: ${err.message}` : 'ok';
  if (opts.warmup > 0) timeFor(buf, opts.warmup);
  const { calls, ns } = timeFor(buf, opts.time);
  return {
    name: packet.name,
    file: path.relative(root, packet.file),
    bytes: buf.length,
    outcome,
    iterations: calls,
    seconds: ns / 1e9,
    ns_per_op: ns / calls,
  };
}

function main() {
  const opts = parseArgs(process.argv.slice(2));
  const results = {};
  for (const packet of opts.packets) {
    const r = bench(packet, opts);
    results[r.name] = r;
    const note = r.outcome === 'ok' ? '' : ` [${r.outcome}]`;
    console.log(`node ar-drone parseNavdata ${r.name}: ${r.ns_per_op.toFixed(1)} ns/op${note}`);
  }
  if (opts.json) {
    const doc = {
      tool: 'bench/parse-navdata.js',
      node: process.version,
      ar_drone: arDroneVersion,
      time_s: opts.time,
      warmup_s: opts.warmup,
      sink,
      results,
    };
    fs.writeFileSync(opts.json, JSON.stringify(doc, null, 2) + '\n');
  }
}

main();
