// The browser page in headless Chromium (Debian's, driven by playwright-core): it
// serves web/dist on 127.0.0.1, runs demo frame 0 on the page's WebGPU adapter
// (SwiftShader), and checks the labels against the native engine's (`sphere demo` on
// llvmpipe, run here first), the mIoU against the native demo's, and a screenshot of
// the viewer for the class colours. Prints both times per frame.
//
//   node tools/web/test/page.test.mjs        (after tools/web/build.sh and cargo build)
//   SCREENSHOT=docs/browser.png ...          also keeps the screenshot there
import { execFileSync } from "node:child_process";
import fs from "node:fs";
import http from "node:http";
import os from "node:os";
import path from "node:path";
import { fileURLToPath } from "node:url";

import { chromium } from "playwright-core";
import { PNG } from "pngjs";

const repo = path.resolve(path.dirname(fileURLToPath(import.meta.url)), "../../..");
const dist = path.join(repo, "web", "dist");
const bin = process.env.SPHERE_BIN || path.join(repo, "target", "debug", "sphere");
const chromiumPath = process.env.CHROMIUM || "/usr/bin/chromium";
const timeoutMs = Number(process.env.PAGE_TIMEOUT_S || 1500) * 1000;

// The page is an egui canvas: its buttons are found by their place in the top bar of
// the screenshot layout (1280 x 800, default egui style), so click where the label is.
async function clickButton(page, label) {
  const at = { "Download labels": [620, 12] }[label];
  await page.mouse.click(at[0], at[1]);
}

function fail(msg) {
  console.error(`FAIL: ${msg}`);
  process.exit(1);
}

for (const [what, p] of [["web/dist (tools/web/build.sh)", path.join(dist, "index.html")],
                          ["the sphere binary (cargo build)", bin],
                          ["chromium (apt-get install chromium)", chromiumPath]]) {
  if (!fs.existsSync(p)) fail(`no ${what} at ${p}`);
}

// 1. The native demo on this machine's adapter: labels, scores, time per frame.
const work = fs.mkdtempSync(path.join(os.tmpdir(), "sphere-web-test-"));
const nativeOut = path.join(work, "native");
const t0 = Date.now();
const demoLog = execFileSync(bin, ["demo", "--out", nativeOut], { encoding: "utf8" });
const nativeWall = (Date.now() - t0) / 1000;
const m = demoLog.match(/(\d+) frames completed, .* in ([\d.]+) s/);
if (!m) fail(`could not read the native demo's summary:\n${demoLog}`);
const nativePerFrame = Number(m[2]) / Number(m[1]);
const nativeLabels = fs.readFileSync(path.join(nativeOut, "sequences", "00", "predictions", "000000.label"));
const nativeScores = JSON.parse(fs.readFileSync(path.join(nativeOut, "scores.json"), "utf8"));

// 2. A static server for web/dist on 127.0.0.1 (WebGPU needs a secure context).
const types = { ".html": "text/html", ".js": "text/javascript", ".wasm": "application/wasm" };
const server = http.createServer((req, res) => {
  const rel = decodeURIComponent(new URL(req.url, "http://x").pathname).replace(/^\/+/, "") || "index.html";
  const file = path.join(dist, rel);
  if (!file.startsWith(dist) || !fs.existsSync(file)) {
    res.writeHead(404);
    res.end();
    return;
  }
  res.writeHead(200, { "Content-Type": types[path.extname(file)] || "application/octet-stream" });
  fs.createReadStream(file).pipe(res);
});
await new Promise((ok) => server.listen(0, "127.0.0.1", ok));
const port = server.address().port;

// 3. The page in headless Chromium.
const browser = await chromium.launch({
  executablePath: chromiumPath,
  headless: true,
  args: [
    "--headless=new", "--no-sandbox", "--enable-unsafe-webgpu",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run",
    // SwiftShader's Vulkan under the compositor too: without it headless Chromium
    // cannot present a WebGPU canvas (no shared-image backing) and loses the device.
    "--enable-features=Vulkan", "--use-vulkan=swiftshader", "--use-angle=swiftshader",
  ],
});
let failure = null;
try {
  const page = await browser.newPage({ viewport: { width: 1280, height: 800 } });
  const logs = [];
  page.on("console", (msg) => logs.push(`${msg.type()}: ${msg.text()}`));
  page.on("pageerror", (e) => logs.push(`pageerror: ${e}`));
  await page.goto(`http://127.0.0.1:${port}/?autorun=0&flat=1`);
  const adapter = await page.evaluate(async () => {
    const a = await navigator.gpu?.requestAdapter();
    if (!a) return null;
    const info = a.info || {};
    return { vendor: info.vendor, architecture: info.architecture, description: info.description,
             features: [...a.features], maxStorageBufferBindingSize: a.limits.maxStorageBufferBindingSize };
  });
  console.log("WebGPU adapter:", JSON.stringify(adapter));
  try {
    await page.waitForFunction(() => window.sphereResult || window.sphereError, null,
                               { timeout: timeoutMs, polling: 1000 });
  } catch (e) {
    throw new Error(`no result in ${timeoutMs / 1000} s; page log:\n${logs.join("\n")}`);
  }
  const error = await page.evaluate(() => window.sphereError || null);
  if (error) throw new Error(`the page failed: ${error}\n${logs.join("\n")}`);
  const r = await page.evaluate(() => {
    const res = window.sphereResult;
    let s = "";
    const b = res.labels;
    for (let i = 0; i < b.length; i += 0x8000) s += String.fromCharCode.apply(null, b.subarray(i, i + 0x8000));
    return { labels: btoa(s), miou: res.miou, scIou: res.scIou, seconds: res.seconds,
             depth: res.depth, stages: res.stages };
  });
  const labels = Buffer.from(r.labels, "base64");

  // Labels: the submission files, voxel by voxel (uint16 raw ids).
  if (labels.length !== nativeLabels.length) throw new Error(`labels: ${labels.length} bytes, native ${nativeLabels.length}`);
  let equal = 0;
  const n = labels.length / 2;
  for (let i = 0; i < n; i++) if (labels.readUInt16LE(2 * i) === nativeLabels.readUInt16LE(2 * i)) equal++;
  const share = equal / n;
  console.log(`labels equal to the native engine's: ${equal} of ${n} voxels (${(100 * share).toFixed(4)} %)`);
  if (share < 0.9999) throw new Error("fewer than 99.99 % of the labels equal the native engine's");

  // Scores: the mIoU the page prints against the native demo's.
  const pct = (v) => (100 * v).toFixed(2);
  console.log(`mIoU: browser ${pct(r.miou)}, native demo ${pct(nativeScores.miou)}; SC IoU ${pct(r.scIou)} / ${pct(nativeScores.sc_iou)}`);
  if (pct(r.miou) !== pct(nativeScores.miou)) throw new Error("the mIoU differs from the native demo's");
  if (r.depth !== "stereo") throw new Error(`the page used depth ${r.depth}, the demo stereo`);

  // The viewer: flat colours (?flat=1), so the classes' palette colours appear as they are.
  await page.waitForTimeout(2000);
  const shotPath = path.join(work, "browser.png");
  await page.screenshot({ path: shotPath });
  const png = PNG.sync.read(fs.readFileSync(shotPath));
  const palette = { road: [255, 0, 255], sidewalk: [75, 0, 75], terrain: [150, 240, 80],
                    vegetation: [0, 175, 0], car: [100, 150, 245], building: [255, 200, 0] };
  const shares = {};
  for (const [name, rgb] of Object.entries(palette)) {
    let count = 0;
    for (let i = 0; i < png.data.length; i += 4) {
      if (Math.abs(png.data[i] - rgb[0]) <= 8 && Math.abs(png.data[i + 1] - rgb[1]) <= 8 &&
          Math.abs(png.data[i + 2] - rgb[2]) <= 8) count++;
    }
    shares[name] = count / (png.width * png.height);
  }
  console.log("screenshot colour shares:", Object.entries(shares).map(([k, v]) => `${k} ${(100 * v).toFixed(2)} %`).join(", "));
  if (shares.road < 0.01) throw new Error("the viewer shows no road colour");
  if (Object.values(shares).filter((v) => v > 0.001).length < 3) throw new Error("fewer than 3 class colours in the viewer");
  if (process.env.SCREENSHOT) fs.copyFileSync(shotPath, path.resolve(repo, process.env.SCREENSHOT));

  // The download button saves the same labels file.
  const [download] = await Promise.all([
    page.waitForEvent("download", { timeout: 30000 }),
    clickButton(page, "Download labels"),
  ]);
  const saved = fs.readFileSync(await download.path());
  if (!saved.equals(labels)) throw new Error("the downloaded labels differ from the page's result");
  console.log(`download: ${download.suggestedFilename()}, ${saved.length} bytes, equal to the result`);

  // A frame dropped onto the page (demo frame 0's image_2, image_3 and calib.txt as
  // files): stereo again, the same labels as the demo frame.
  const seqDir = path.join(nativeOut, "input", "sequences", "00");
  const files = [
    ["image_2_000000.png", path.join(seqDir, "image_2", "000000.png"), "image/png"],
    ["image_3_000000.png", path.join(seqDir, "image_3", "000000.png"), "image/png"],
    ["calib.txt", path.join(seqDir, "calib.txt"), "text/plain"],
  ].map(([name, p, type]) => ({ name, type, b64: fs.readFileSync(p).toString("base64") }));
  await page.evaluate((files) => {
    window.sphereResult = null;
    const dt = new DataTransfer();
    for (const f of files) {
      const bytes = Uint8Array.from(atob(f.b64), (c) => c.charCodeAt(0));
      dt.items.add(new File([bytes], f.name, { type: f.type }));
    }
    const canvas = document.getElementById("sphere_canvas");
    for (const type of ["dragenter", "dragover", "drop"]) {
      canvas.dispatchEvent(new DragEvent(type, { dataTransfer: dt, bubbles: true, cancelable: true }));
    }
  }, files);
  await page.waitForFunction(() => (window.sphereResult && window.sphereResult.name === "dropped frame") || window.sphereError,
                             null, { timeout: timeoutMs, polling: 1000 });
  const dropped = await page.evaluate(() => {
    const res = window.sphereResult;
    if (!res) return { error: window.sphereError };
    let s = "";
    for (let i = 0; i < res.labels.length; i += 0x8000) s += String.fromCharCode.apply(null, res.labels.subarray(i, i + 0x8000));
    return { labels: s.length, same: btoa(s), depth: res.depth };
  });
  if (dropped.error) throw new Error(`the dropped frame failed: ${dropped.error}`);
  if (!Buffer.from(dropped.same, "base64").equals(labels) || dropped.depth !== "stereo") {
    throw new Error("the dropped frame's labels differ from demo frame 0's");
  }
  console.log("dropped frame (image_2, image_3, calib.txt): the same labels as demo frame 0, stereo depth");

  console.log(`time per frame: browser (SwiftShader WebGPU) ${r.seconds.toFixed(2)} s, ` +
              `native (sphere demo, ${nativePerFrame.toFixed(2)} s/frame over 3 frames; ${nativeWall.toFixed(1)} s with start-up)`);
  console.log("browser stages (device s):", JSON.stringify(r.stages));
  await page.close();

  // Without WebGPU the page says so instead of showing an empty canvas.
  const plain = await chromium.launch({ executablePath: chromiumPath, headless: true,
    args: ["--headless=new", "--no-sandbox", "--disable-features=WebGPU", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run"] });
  try {
    const p2 = await plain.newPage();
    await p2.goto(`http://127.0.0.1:${port}/`);
    await p2.waitForFunction(() => window.sphereError, null, { timeout: 60000 });
    const shown = await p2.evaluate(() => {
      const box = document.getElementById("sphere_error");
      return { text: box.textContent, visible: getComputedStyle(box).display !== "none" };
    });
    if (!shown.visible || !/no WebGPU/.test(shown.text)) throw new Error(`no WebGPU message on the page: ${JSON.stringify(shown)}`);
    console.log(`without WebGPU the page shows: "${shown.text}"`);
  } finally {
    await plain.close();
  }
} catch (e) {
  failure = e;
} finally {
  await browser.close();
  server.close();
}
if (failure) fail(failure.message || String(failure));
console.log("PASS");
