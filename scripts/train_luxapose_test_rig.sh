#!/usr/bin/env bash
# Regenerate models/luxapose_test_rig.json and results/sim_to_real/ end to end:
# randomised renders -> models -> held-out and real-photo report (see results/sim_to_real/summary.md).
# Arguments are passed on to scripts/train_luxapose_test_rig.py (--seed N, --data DIR, --workers N, --stage ...).
set -euo pipefail
cd "$(dirname "$0")/.."
exec .venv/bin/python scripts/train_luxapose_test_rig.py "$@"
