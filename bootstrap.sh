#!/usr/bin/env bash
# One-step set-up for vlp_sim, then the main job or the tests.
#   bash bootstrap.sh main   # set up, then run the paper's experiment into out/paper_double_led
#   bash bootstrap.sh test   # set up, then run the test suite
# Set-up: the system LLVM library Mitsuba's LLVM variants need (Debian's libllvm19,
# installed with apt-get when missing and possible), a virtual environment in .venv,
# and the package with its test and Dask extras. Re-running skips what is done: no
# apt-get once an LLVM >= 17 is found, no pip while pyproject.toml is unchanged.
set -euo pipefail
cd "$(dirname "$0")"
task="${1:-test}"; shift || true

# Any LLVM >= 17 shared library, as vlp_sim/backend.py looks for (globs that match
# nothing stay literal, hence the -e test on each).
have_llvm() {
  local f v
  for f in /usr/lib/llvm-*/lib/libLLVM*.so* /usr/lib/*-linux-gnu/libLLVM-*.so* /usr/lib/*-linux-gnu/libLLVM.so.*; do
    [ -e "$f" ] || continue
    v=$(printf '%s' "$f" | sed -nE 's/.*(llvm-|LLVM-|LLVM\.so\.)([0-9]+).*/\2/p')
    [ -n "$v" ] && [ "$v" -ge 17 ] && return 0
  done
  return 1
}
if ! have_llvm; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    echo "bootstrap: installing libllvm19 (Mitsuba's LLVM variants need it)" >&2
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19) >&2 \
      || echo "bootstrap: could not install libllvm19; vlp_sim will fall back to a scalar variant" >&2
  else
    echo "bootstrap: no LLVM >= 17 found and cannot install libllvm19 (needs root and apt-get); vlp_sim will fall back to a scalar variant" >&2
  fi
fi

PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.vlp_sim_installed
want="$(cat pyproject.toml | sha1sum | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  .venv/bin/python -m pip install -q --upgrade pip >&2 || true
  # setuptools reports every editable install of a package-dir layout with an
  # informational "Editable installation" warning (pip shows backend warnings):
  # ignore that one message only; errors and every other warning still show.
  PYTHONWARNINGS="ignore:Editable installation:UserWarning${PYTHONWARNINGS:+,$PYTHONWARNINGS}" \
    .venv/bin/python -m pip install -q -e ".[test,dask]" >&2
  echo "$want" > "$stamp"
fi
# Numba compiles the detector's kernels once per install (tens of seconds on a slow
# machine, then cached): do it here rather than in the first command that detects.
.venv/bin/python -c "from vlp_sim.vlp.detection import compile_kernels; compile_kernels()" >&2

case "$task" in
  main)
    exec .venv/bin/vlp-sim experiment experiments/paper_double_led.toml --out out/paper_double_led --workers 2 "$@" ;;
  test)
    exec .venv/bin/python -m pytest "$@" ;;
  *)
    echo "usage: bash bootstrap.sh main|test [extra args]" >&2; exit 2 ;;
esac
