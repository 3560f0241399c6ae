#!/usr/bin/env bash
# One command from a fresh machine: install into .venv (with the image baselines' packages), then
# run the demo. Extra arguments go to `cgisnet demo` (for example --out DIR).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/install.sh" baselines  # OpenCV for the demo's SIFT + BoW baseline
exec "$root/.venv/bin/cgisnet" demo "$@"
