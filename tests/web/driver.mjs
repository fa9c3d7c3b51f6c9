// Drives one headless Chromium for the browser tests and the viewer benchmark.
//
// The browser starts once; the script then reads JSON commands on stdin, one per line,
// and answers each with one JSON line on stdout (same order). Every answer carries
//   ok, result, error      what the command did (error: why it failed, one line)
//   console, page_errors   console messages and uncaught page errors since the last answer
//   lightslab              {error, info, fps} of window.lightslab, or null without a page
// Commands ({"op": ..., ...}):
//   open   {url, viewport: [w, h], timeout_ms}   fresh context + page, waits for
//          window.lightslab.ready (result.ready_error: its rejection, if any)
//   pixels {}                       window.lightslab.pixels() as base64 RGBA, top row first
//   eval   {js}                     page.evaluate(js): an expression, promises awaited
//   wait   {js, timeout_ms}         until the expression is truthy
//   mouse  {action: drag|wheel|click, from, to, at, steps, dx, dy, button}
//   key    {key, delay_ms}          keyboard.press
//   fill   {selector, value}        set an <input> (range included), firing input/change
//   select {selector, value}        a <select>'s option
//   click  {selector}
//   quit   {}
// playwright-core comes from web/node_modules (a devDependency of the page); the browser
// is the system's `chromium`, never a downloaded one.

import { spawnSync } from "node:child_process";
import { mkdtempSync, rmSync } from "node:fs";
import { createRequire } from "node:module";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { createInterface } from "node:readline";

const require = createRequire(new URL("../../web/package.json", import.meta.url));
const { chromium } = require("playwright-core");

// SwiftShader gives WebGL2 without a GPU; the rest keeps a test browser quiet and
// reproducible (no network beyond the page, no updates, no first-run UI).
const FLAGS = [
  "--headless",
  "--no-sandbox",
  "--enable-unsafe-swiftshader",
  "--disable-background-networking",
  "--disable-component-update",
  "--disable-sync",
  "--no-first-run",
];

function which(name) {
  const r = spawnSync("sh", ["-c", `command -v ${name}`], { encoding: "utf8" });
  const path = r.stdout.trim();
  if (r.status !== 0 || !path) throw new Error(`${name} not found on PATH`);
  return path;
}

const userDataDir = mkdtempSync(join(tmpdir(), "lightslab-chromium-"));
// Only our flags: Playwright's defaults would add switches the tests did not choose.
// The pipe is how Playwright talks to the browser; the profile is fresh and empty.
const browser = await chromium.launch({
  executablePath: which("chromium"),
  ignoreDefaultArgs: true,
  args: [...FLAGS, `--user-data-dir=${userDataDir}`, "--remote-debugging-pipe", "--no-startup-window"],
});

let context = null;
let page = null;
let consoleLog = [];
let pageErrors = [];

async function openPage(cmd) {
  if (context) await context.close();
  const [width, height] = cmd.viewport ?? [800, 600];
  // a fresh context per page: no cache or storage carried from one load to the next
  context = await browser.newContext({ viewport: { width, height }, deviceScaleFactor: 1 });
  page = await context.newPage();
  page.setDefaultTimeout(cmd.timeout_ms ?? 30000);
  page.on("console", (m) => consoleLog.push({ type: m.type(), text: m.text(), url: m.location().url ?? "" }));
  page.on("pageerror", (e) => pageErrors.push(String(e && e.stack ? e.stack : e)));
  const response = await page.goto(cmd.url, { waitUntil: "load" });
  await page.waitForFunction(() => window.lightslab && window.lightslab.ready);
  // `ready` may reject or resolve with `error` set when loading fails: accept both
  const readyError = await page.evaluate(async () => {
    try {
      await window.lightslab.ready;
      return null;
    } catch (e) {
      return String(e && e.message ? e.message : e);
    }
  });
  return { status: response ? response.status() : null, ready_error: readyError };
}

async function pixels() {
  return page.evaluate(() => {
    const px = window.lightslab.pixels();
    const canvas = document.querySelector("canvas");
    // btoa takes a binary string; build it in chunks (apply() has an argument limit)
    let s = "";
    for (let i = 0; i < px.length; i += 0x8000) {
      s += String.fromCharCode.apply(null, px.subarray(i, i + 0x8000));
    }
    return { width: canvas ? canvas.width : null, height: canvas ? canvas.height : null, rgba: btoa(s) };
  });
}

async function mouse(cmd) {
  const m = page.mouse;
  if (cmd.action === "drag") {
    await m.move(cmd.from[0], cmd.from[1]);
    await m.down({ button: cmd.button ?? "left" });
    await m.move(cmd.to[0], cmd.to[1], { steps: cmd.steps ?? 10 });
    await m.up({ button: cmd.button ?? "left" });
  } else if (cmd.action === "wheel") {
    await m.move(cmd.at[0], cmd.at[1]);
    await m.wheel(cmd.dx ?? 0, cmd.dy ?? 0);
  } else if (cmd.action === "click") {
    await m.click(cmd.at[0], cmd.at[1], { button: cmd.button ?? "left" });
  } else {
    throw new Error(`unknown mouse action ${cmd.action}`);
  }
  return null;
}

function needPage() {
  if (!page) throw new Error("no page open (send open first)");
  return page;
}

async function run(cmd) {
  switch (cmd.op) {
    case "open":
      return openPage(cmd);
    case "pixels":
      needPage();
      return pixels();
    case "eval":
      return needPage().evaluate(cmd.js);
    case "wait":
      await needPage().waitForFunction(cmd.js, null, { timeout: cmd.timeout_ms ?? 30000 });
      return null;
    case "mouse":
      needPage();
      return mouse(cmd);
    case "key":
      await needPage().keyboard.press(cmd.key, { delay: cmd.delay_ms ?? 0 });
      return null;
    case "fill":
      await needPage().fill(cmd.selector, String(cmd.value));
      return null;
    case "select":
      await needPage().selectOption(cmd.selector, String(cmd.value));
      return null;
    case "click":
      await needPage().click(cmd.selector);
      return null;
    default:
      throw new Error(`unknown op ${cmd.op}`);
  }
}

async function lightslabState() {
  if (!page) return null;
  try {
    return await page.evaluate(() =>
      window.lightslab
        ? { error: window.lightslab.error ?? null, info: window.lightslab.info ?? null, fps: window.lightslab.fps ?? null }
        : null,
    );
  } catch {
    return null; // page gone or navigating: nothing to report
  }
}

async function shutdown() {
  await browser.close().catch(() => {});
  rmSync(userDataDir, { recursive: true, force: true });
}

const lines = createInterface({ input: process.stdin, crlfDelay: Infinity });
for await (const line of lines) {
  if (!line.trim()) continue;
  let cmd;
  let answer;
  try {
    cmd = JSON.parse(line);
    if (cmd.op === "quit") break;
    answer = { ok: true, result: (await run(cmd)) ?? null, error: null };
  } catch (e) {
    answer = { ok: false, result: null, error: String(e && e.message ? e.message : e).split("\n")[0] };
  }
  answer.lightslab = await lightslabState();
  answer.console = consoleLog;
  answer.page_errors = pageErrors;
  consoleLog = [];
  pageErrors = [];
  process.stdout.write(JSON.stringify(answer) + "\n");
}
await shutdown();
