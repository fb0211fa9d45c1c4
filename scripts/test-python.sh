#!/usr/bin/env bash
# The Python suite of cde-py: creates (once) a venv with maturin, gymnasium, numpy and pytest from
# PyPI, builds the cde_rs wheel with `maturin build --release`, installs it and runs pytest on
# cde-py/tests. `cargo test --workspace --release` runs this through cde-py/tests/python.rs.
#
# Environment:
#   CDE_PY_VENV        the venv (default: $CARGO_TARGET_DIR/../venv-py, or target/venv-py)
#   CDE_PY_TARGET_DIR  cargo target dir of the wheel build (default: the workspace's own,
#                      $CARGO_TARGET_DIR or target/, so the wheel reuses every dependency the
#                      workspace built with the same features: 211 s (its venv's pip installs
#                      included) against 348 s in a dir of its own (venv ready), one after the
#                      other on the 2-core machine. `cargo test` holds no lock
#                      on it while tests run; another cargo building there makes this one wait)
#   PYTHON             the interpreter that makes the venv (default: python3, >= 3.10)
#   PYTEST_ARGS        extra pytest arguments (e.g. "-k vector -x")
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
if [ -n "${CARGO_TARGET_DIR:-}" ]; then
  venv_default="$CARGO_TARGET_DIR/../venv-py"
  target_default="$CARGO_TARGET_DIR"
else
  venv_default="$repo/target/venv-py"
  target_default="$repo/target"
fi
venv="${CDE_PY_VENV:-$venv_default}"
target="${CDE_PY_TARGET_DIR:-$target_default}"
python="${PYTHON:-python3}"
requirements=("maturin==1.16.*" "gymnasium>=1.1" "numpy>=1.24" "pytest")

started=$(date +%s)
stamp="$venv/.cde-py-requirements"
if [ ! -x "$venv/bin/python" ]; then
  echo "+ $python -m venv $venv"
  "$python" -m venv "$venv" || {
    echo "could not create a venv with $python; on Debian/Ubuntu: apt-get install python3-venv" >&2
    exit 1
  }
fi
if [ "$(cat "$stamp" 2>/dev/null)" != "${requirements[*]}" ]; then
  echo "+ pip install ${requirements[*]}"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "${requirements[@]}"
  echo "${requirements[*]}" >"$stamp"
fi

wheels="$target/wheels"
rm -rf "$wheels"
echo "+ maturin build --release (CARGO_TARGET_DIR=$target)"
CARGO_TARGET_DIR="$target" "$venv/bin/maturin" build --release --quiet \
  --manifest-path "$repo/cde-py/Cargo.toml" --interpreter "$venv/bin/python" --out "$wheels"
built=$(date +%s)
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --force-reinstall --no-deps "$wheels"/cde_rs-*.whl

echo "+ pytest cde-py/tests"
cd "$repo/cde-py"
# shellcheck disable=SC2086
"$venv/bin/python" -m pytest -q -p no:cacheprovider tests ${PYTEST_ARGS:-}
echo "test-python: wheel built in $((built - started)) s, total $(($(date +%s) - started)) s"
