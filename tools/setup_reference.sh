#!/usr/bin/env bash
# Create the PyTorch reference venv (pinned versions), check that the committed golden
# fixtures regenerate byte for byte, and run the reference's pytest suite.
#
#   tools/setup_reference.sh           # venv + fixtures check + pytest
#   tools/setup_reference.sh --regen   # rewrite tests/fixtures/tiny/ instead of checking
#
# Needs network access to PyPI on first use (torch 2.15.0 is ~5 GB with its CUDA
# libraries, unused on CPU). Never run in CI: the Rust tests do not need torch.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${SPHERE_REF_VENV:-$ROOT/.venv-ref}"
PY="$VENV/bin/python"

if [ ! -x "$PY" ]; then
  python3 -m venv "$VENV"
fi
if ! "$PY" -c 'import torch, sys; sys.exit(torch.__version__.split("+")[0] != "2.15.0")' 2>/dev/null; then
  "$VENV/bin/pip" install -q torch==2.15.0
fi
"$VENV/bin/pip" install -q numpy==2.4.6 pillow==13.0.0 safetensors==0.8.0 pytest==9.2.0

cd "$ROOT"
if [ "${1:-}" = "--regen" ]; then
  "$PY" tools/reference/make_goldens.py
else
  "$PY" tools/reference/make_goldens.py --check
fi
"$PY" -m pytest -q tools/reference/tests
