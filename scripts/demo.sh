#!/usr/bin/env bash
# One command from a fresh machine: install into .venv, then run the demo. Extra arguments go to
# `cgisnet demo` (for example --out DIR).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/install.sh"
exec "$root/.venv/bin/cgisnet" demo "$@"
