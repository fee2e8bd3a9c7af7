#!/usr/bin/env bash
# Create models/.venv with the pinned Python stack. Idempotent: re-runs only when
# requirements.txt changed since the last successful install.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
venv="$here/.venv"
stamp="$venv/.requirements.sha256"
want=$(sha256sum "$here/requirements.txt" | cut -d' ' -f1)
# Importable everywhere in the venv: this folder on its path (what `pip install -e .` of
# pyproject.toml would give, without a build). Cheap, so it runs every time.
put_on_path() {
  local site
  site=$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
  echo "$here" >"$site/graft-models.pth"
}
if [[ -x "$venv/bin/python" && -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
  put_on_path
  exit 0
fi
[[ -x "$venv/bin/python" ]] || python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --upgrade pip
"$venv/bin/python" -m pip install --quiet -r "$here/requirements.txt"
put_on_path
echo "$want" >"$stamp"
echo "Python venv ready in $venv"
