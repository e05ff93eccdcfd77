#!/usr/bin/env bash
# Builds the browser page into web/dist/: index.html, sphere_web.js and
# sphere_web_bg.wasm, static files to serve from any web server (WebGPU needs https
# or localhost). Needs the wasm32 target and wasm-bindgen-cli matching Cargo.lock:
#   rustup target add wasm32-unknown-unknown
#   cargo install wasm-bindgen-cli --version 0.2.130
# PROFILE=dev builds faster and runs slower (CI uses it for the test).
set -euo pipefail
cd "$(dirname "$0")/../.."
profile="${PROFILE:-release}"
want=$(grep -A1 '^name = "wasm-bindgen"$' Cargo.lock | sed -n 's/^version = "\(.*\)"/\1/p')
have=$(wasm-bindgen --version 2>/dev/null | awk '{print $2}' || true)
if [ "$have" != "$want" ]; then
  echo "wasm-bindgen-cli $want is needed (found: ${have:-none}):" >&2
  echo "  cargo install wasm-bindgen-cli --version $want" >&2
  exit 1
fi
cargo build -p sphere-web --lib --target wasm32-unknown-unknown --profile "$profile"
dir=$([ "$profile" = dev ] && echo debug || echo "$profile")
rm -rf web/dist.tmp
mkdir -p web/dist.tmp
wasm-bindgen --target web --no-typescript --out-dir web/dist.tmp \
  "target/wasm32-unknown-unknown/$dir/sphere_web.wasm"
cp web/static/index.html web/dist.tmp/
rm -rf web/dist
mv web/dist.tmp web/dist
du -b web/dist/* | awk '{printf "%-40s %8.1f MB\n", $2, $1 / 1e6}'
