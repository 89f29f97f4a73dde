#!/usr/bin/env bash
# Install what the landmark picker's browser tests need, if it is missing:
#   - Debian's chromium (apt-get; needs root: `playwright install` cannot download browsers here)
#   - the playwright Python package, at the version pinned in pyproject's `browser` extra,
#     into the venv of PYTHON (first argument, default: .venv/bin/python of the repo)
# Prints the chromium path on success.  Exits 3 with one line on stderr naming what could not
# be installed (tests/test_picker_browser.py then skips with that reason).
set -uo pipefail
HERE="$(cd "$(dirname "$0")/../../.." && pwd)"
PYTHON="${1:-$HERE/.venv/bin/python}"
fail() { echo "browser tests: $*" >&2; exit 3; }

find_chromium() { command -v chromium || command -v chromium-browser || true; }

if [ -z "$(find_chromium)" ]; then
  [ "$(id -u)" = 0 ] || fail "chromium is not installed and this is not root (run: sudo apt-get install -y chromium)"
  command -v apt-get >/dev/null || fail "chromium is not installed and there is no apt-get here"
  export DEBIAN_FRONTEND=noninteractive
  { apt-get update -q && apt-get install -y -q chromium; } >/tmp/estopmotion-chromium-install.log 2>&1 \
    || fail "apt-get install chromium failed (no network?); see /tmp/estopmotion-chromium-install.log"
  [ -n "$(find_chromium)" ] || fail "apt-get installed chromium but no chromium command was found"
fi

PIN="$(sed -n 's/^browser = \["\(playwright==[^"]*\)"\]/\1/p' "$HERE/pyproject.toml")"
[ -n "$PIN" ] || PIN="playwright"
if ! "$PYTHON" -c "import playwright.sync_api" 2>/dev/null; then
  [ -x "$PYTHON" ] || fail "no Python at $PYTHON"
  "$PYTHON" -m pip install -q "$PIN" >/tmp/estopmotion-playwright-install.log 2>&1 \
    || fail "pip install $PIN failed (no network?); see /tmp/estopmotion-playwright-install.log"
fi
find_chromium
