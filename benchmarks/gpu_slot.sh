#!/usr/bin/env bash
# The paper protocol in pieces of at most 9 minutes on a shared GPU; see benchmarks/gpu_slot.py
# (same arguments). PYTHON picks the interpreter (default python3).
set -euo pipefail
exec "${PYTHON:-python3}" "$(dirname "${BASH_SOURCE[0]}")/gpu_slot.py" "$@"
