#!/usr/bin/env bash
# The wheel works outside the checkout: build it, install it into a fresh virtual environment
# in a temporary folder, and from there run `nmcompare --version`, `nmcompare stress --quick`
# and the README's Python example (the ```python block under "From Python").
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
python="${PYTHON:-python3}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$repo/.venv/bin/pip" wheel --quiet --no-deps --wheel-dir "$work/dist" "$repo"
"$python" -m venv "$work/venv"
"$work/venv/bin/pip" install --quiet --upgrade pip
"$work/venv/bin/pip" install --quiet "$work"/dist/nmcompare-*.whl
cd "$work"  # nothing of the checkout is on the path from here
"$work/venv/bin/nmcompare" --version
"$work/venv/bin/nmcompare" stress --quick --out "$work/stress"
sed -n '/^```python$/,/^```$/p' "$repo/README.md" | sed '1d;$d' > "$work/example.py"
test -s "$work/example.py" || { echo "wheel_check: no python block in README.md" >&2; exit 1; }
"$work/venv/bin/python" "$work/example.py"
echo "wheel_check: the wheel runs outside the checkout"
