#!/usr/bin/env bash
# Build the Mazin-lab pipeline's environment (mkidpipeline 1.9.0, Python 3.10) in
# .venv-mkidpipeline inside the clone, for tests/wfs/test_mkid_pipeline_interop.py, and print
# its interpreter on stdout. Without a Python 3.10 it prints nothing and the test skips.
# mkidpipeline 1.9.0 needs setuptools<81 (it imports pkg_resources) and drizzle<2.
# Usage: PY=$(bash .ci/mkidpipeline_env.sh)  (about 1.5 min on 2 cores, cold pip cache)
set -uo pipefail
cd "$(dirname "$0")/.."
py310=""
for candidate in "${POLYPWFS_PYTHON310:-}" python3.10 /root/.pyenv/versions/3.10.13/bin/python3.10; do
  # the interpreter must run and be 3.10 (a pyenv shim can exist and still refuse to run)
  if [ -n "$candidate" ] && "$candidate" -c 'import sys; assert sys.version_info[:2] == (3, 10)' >/dev/null 2>&1; then
    py310=$(command -v "$candidate"); break
  fi
done
if [ -z "$py310" ]; then
  echo "mkidpipeline_env: no Python 3.10 found: the pipeline interoperability test will skip" >&2
  exit 0
fi
env_dir=.venv-mkidpipeline
start=$(date +%s)
if [ ! -x "$env_dir/bin/python" ] || ! "$env_dir/bin/python" -c "import mkidpipeline.photontable" >/dev/null 2>&1; then
  rm -rf "$env_dir"
  "$py310" -m venv "$env_dir" || exit 0
  "$env_dir/bin/python" -m pip install --quiet --no-cache-dir "setuptools<81" "drizzle<2" "mkidpipeline==1.9.0" 2>&1 \
    | grep -v "^WARNING: Location" >&2
fi
if "$env_dir/bin/python" -c "import mkidpipeline.photontable, mkidpipeline.steps.buildhdf" >/dev/null 2>&1; then
  echo "mkidpipeline_env: ready in $(( $(date +%s) - start )) s" >&2
  echo "$PWD/$env_dir/bin/python"
else
  echo "mkidpipeline_env: mkidpipeline 1.9.0 did not install: the interoperability test will skip" >&2
fi
