// Drives the ADIS dashboard in headless Chromium (Debian's `chromium`, through playwright-core
// pinned in tests/browser/package.json): the page loads and shows every drone with telemetry,
// a click on drone 1's "Take off" is acknowledged and the drone flies, a controller starts from
// the list, a click on the map moves its set-point there, a screenshot is written, and the
// EMERGENCY button cuts the motors.
//
//   node tests/browser/dashboard.js URL SCREENSHOT.png
//
// Prints one JSON object with what it saw; exits non-zero on the first failed step. The
// caller (tests/it/dashboard_browser.rs) checks the simulator's ground truth.
"use strict";
const { chromium } = require("playwright-core");

const [url, shot] = process.argv.slice(2);
if (!url || !shot) {
  console.error("usage: node dashboard.js URL SCREENSHOT.png");
  process.exit(2);
}
const executablePath = process.env.ADIS_CHROMIUM || "/usr/bin/chromium";

async function main() {
  const browser = await chromium.launch({ executablePath, headless: true, args: ["--no-sandbox"] });
  const out = { url };
  try {
    const page = await browser.newPage({ viewport: { width: 1440, height: 860 } });
    const errors = [];
    page.on("pageerror", e => errors.push(String(e)));
    await page.goto(url, { waitUntil: "load", timeout: 15000 });
    // Every drone of the layout has a panel, and telemetry fills it.
    const ids = await page.evaluate(async () => (await (await fetch("/api/layout")).json()).drones.map(d => d.id));
    out.drones = ids;
    if (ids.length < 1) throw new Error("the layout lists no drone");
    for (const id of ids) {
      await page.waitForFunction(
        id => { const e = document.querySelector(`#drone-${id} [data-field=phase]`); return e && e.textContent.startsWith("Landed"); },
        id, { timeout: 15000 });
    }
    out.phases_before = await page.$$eval("[data-field=phase]", es => es.map(e => e.textContent));
    await page.waitForFunction(() => document.getElementById("conn").textContent === "live", null, { timeout: 5000 });
    // Take off drone 1 with a click.
    // ("refused: Busy" while the firmware's navdata handshake with the drone is not done: a
    // user would click again, and so does this.)
    const t0 = Date.now();
    const finals = () => page.$$eval("#log-cmds div", ds => ds.map(d => d.textContent).filter(t => /^drone 1: takeoff: (ok|refused|no ack)/.test(t)));
    for (let attempt = 1; ; attempt++) {
      const before = (await finals()).length;
      await page.click("#drone-1 [data-action=takeoff]");
      await page.waitForFunction(n => [...document.querySelectorAll("#log-cmds div")].filter(d => /^drone 1: takeoff: (ok|refused|no ack)/.test(d.textContent)).length > n, before, { timeout: 20000 });
      out.takeoff_log = (await finals())[0];
      out.takeoff_clicks = attempt;
      if (!/refused: Busy/.test(out.takeoff_log) || attempt >= 10) break;
      await page.waitForTimeout(500);
    }
    if (!/takeoff: ok/.test(out.takeoff_log)) throw new Error(`take-off not acknowledged: ${out.takeoff_log}`);
    await page.waitForFunction(() => document.querySelector("#drone-1 [data-field=phase]").textContent.startsWith("Flying"), null, { timeout: 15000 });
    out.flying_after_s = (Date.now() - t0) / 1000;
    // A controller, then a click on the map: the set-point goes there.
    await page.selectOption("#drone-1 [data-field=ctlselect]", "hover");
    await page.click("#drone-1 [data-action=start]");
    await page.waitForFunction(() => [...document.querySelectorAll("#log-cmds div")].some(d => /start hover: ok/.test(d.textContent)), null, { timeout: 20000 });
    const target = [0.4, 0.3];
    const px = await page.evaluate(t => {
      const c = document.getElementById("map"), r = c.getBoundingClientRect();
      const [x, y] = view.toPx(t);
      return [r.left + x * r.width / c.width, r.top + y * r.height / c.height];
    }, target);
    await page.mouse.click(px[0], px[1]);
    await page.waitForFunction(() => [...document.querySelectorAll("#log-cmds div")].some(d => /setpoint .*: ok/.test(d.textContent)), null, { timeout: 20000 });
    const until = Date.now() + 8000;
    for (;;) {
      const p = await page.evaluate(async () => {
        const s = await (await fetch("/api/state")).json();
        const d = s.drones.find(d => d.id === 1);
        return d && d.telemetry && d.telemetry.setpoint_world_m;
      });
      if (p && Math.hypot(p[0] - target[0], p[1] - target[1]) < 0.02) { out.setpoint = p; break; }
      if (Date.now() > until) throw new Error(`set-point not at ${target} after the map click: ${JSON.stringify(p)}`);
      await page.waitForTimeout(200);
    }
    // Let the map draw trails and the plots fill, then keep a picture.
    await page.waitForTimeout(5000);
    out.markers_on_map = await page.evaluate(() => state.markers.map(m => m.id));
    out.debug_legend = await page.$eval("#drone-1 [data-field=legend]", e => e.textContent);
    await page.screenshot({ path: shot, fullPage: true });
    out.screenshot = shot;
    // Last, the red button: the motors stop (the caller sees the drone fall in the truth).
    await page.click("#drone-1 [data-action=emergency]");
    await page.waitForFunction(() => [...document.querySelectorAll("#log-cmds div")].some(d => /drone 1: emergency: ok/.test(d.textContent)), null, { timeout: 20000 });
    out.emergency_log = (await page.$$eval("#log-cmds div", ds => ds.map(d => d.textContent).filter(t => /emergency/.test(t))))[0];
    await page.waitForFunction(() => document.querySelector("#drone-1 [data-field=phase]").textContent.startsWith("Emergency"), null, { timeout: 20000 });
    out.phase_after_emergency = await page.$eval("#drone-1 [data-field=phase]", e => e.textContent);
    out.page_errors = errors;
    if (errors.length) throw new Error(`errors in the page: ${errors.join("; ")}`);
    console.log(JSON.stringify(out));
  } finally {
    await browser.close();
  }
}

main().catch(e => { console.error(String(e && e.stack || e)); process.exit(1); });
