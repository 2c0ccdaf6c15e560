#!/usr/bin/env bash
# Regenerate results/led_id/ and models/paper_rig.json end to end (see results/led_id/README.md).
# Arguments are passed on to scripts/run_led_id.py (--data DIR, --workers N, --stage ...).
set -euo pipefail
cd "$(dirname "$0")/.."
exec .venv/bin/python scripts/run_led_id.py "$@"
