#!/usr/bin/env bash
# The package as a user gets it: build the wheel, check that it holds exactly one top-level
# package (triplet_at) and the samples, install it (not editable) into a fresh virtual
# environment, run `triplet-at --version` and `triplet-at info` on the bundled sample from
# outside the checkout, and check the layer contracts (import-linter) on the installed tree.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

echo "package: building the wheel"
.venv/bin/python -m pip wheel --no-deps -q -w "$work/dist" . >"$work/build.log" 2>&1 || { cat "$work/build.log" >&2; exit 1; }
wheel=$(ls "$work"/dist/triplet_at-*.whl)
.venv/bin/python - "$wheel" <<'PY'
import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).namelist()
tops = sorted({n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")})
assert tops == ["triplet_at"], f"the wheel must hold exactly one top-level package, not {tops}"
for sample in ("strasbourg/strasbourg-op0.tat", "synthetic/synthetic-strip.tat", "calgary_pair/calgary-pair.tat"):
    assert f"triplet_at/resources/{sample}" in names, f"sample {sample} missing from the wheel"
print(f"package: wheel {sys.argv[1].rsplit('/', 1)[-1]}: one top-level package, {len(names)} files, samples inside")
PY

echo "package: installing it into a fresh virtual environment"
"${PYTHON:-python3}" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q "$wheel" import-linter >"$work/install.log" 2>&1 || { cat "$work/install.log" >&2; exit 1; }
cd "$work"  # outside the checkout: nothing of the source tree on the path
"$work/venv/bin/triplet-at" --version
sample=$("$work/venv/bin/python" -c 'from triplet_at.core.samples import default_sample; print(default_sample())')
case "$sample" in "$root"/*) echo "package: the sample comes from the checkout, not the wheel: $sample" >&2; exit 1;; esac
"$work/venv/bin/triplet-at" info "$sample" >"$work/info.txt"
head -n 2 "$work/info.txt" | sed 's/^/package: info: /'
cp "$root/pyproject.toml" "$work/contracts.toml"
"$work/venv/bin/lint-imports" --config "$work/contracts.toml" 2>/dev/null | grep -E "KEPT|BROKEN|Contracts:" | sed 's/^/package: /'
"$work/venv/bin/lint-imports" --config "$work/contracts.toml" >/dev/null 2>&1 || { echo "package: a layer contract is broken" >&2; exit 1; }
