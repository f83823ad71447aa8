// Reads the video of the drone at argv[2] through the npm `ar-drone` client's own video path
// (client.getVideoStream(), its TcpVideoStream on port 5555, piped into its PaVEParser), as
// node-ar-drone's save-video-stream example does, and prints one JSON line of what the parser
// emitted. Run by tests/it/sim_video.rs against `adis sim`.
'use strict';
const path = require('path');
const arDrone = require(path.join(__dirname, '../../bench/node_modules/ar-drone'));
const PaVEParser = require(path.join(__dirname, '../../bench/node_modules/ar-drone/lib/video/PaVEParser'));

const ip = process.argv[2] || '127.0.0.1';
const want = Number(process.argv[3] || 20);
const client = arDrone.createClient({ ip });
const seen = { frames: 0, signatures: [], codecs: [], sizes: [], frameTypes: [], numbers: [],
               headerSizes: [], startsWithSps: 0, errors: [] };
const parser = new PaVEParser();
parser.on('error', (e) => seen.errors.push(String(e && e.message)));
parser.on('data', (f) => {
  seen.frames++;
  const add = (list, v) => { if (!list.includes(v)) list.push(v); };
  add(seen.signatures, f.signature);
  add(seen.codecs, f.video_codec);
  add(seen.sizes, `${f.display_width}x${f.display_height}/${f.encoded_stream_width}x${f.encoded_stream_height}`);
  add(seen.frameTypes, f.frame_type);
  add(seen.headerSizes, f.header_size);
  seen.numbers.push(f.frame_number);
  const p = f.payload;
  if (p.length > 5 && p[0] === 0 && p[1] === 0 && p[2] === 0 && p[3] === 1 && (p[4] & 0x1f) === 7
      && f.header1_size > 0 && f.header2_size > 0) {
    seen.startsWithSps++;
  }
  if (seen.frames >= want) finish();
});
const video = client.getVideoStream();
video.on('error', (e) => seen.errors.push(String(e && e.message)));
video.pipe(parser);
function finish() {
  console.log(JSON.stringify(seen));
  process.exit(0);
}
setTimeout(() => { seen.errors.push('timeout'); finish(); }, 20000);
