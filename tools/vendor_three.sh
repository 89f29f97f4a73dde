#!/usr/bin/env bash
# Refresh the three.js files the landmark picker ships (src/estopmotion/picker/static/vendor/).
#
# Usage: tools/vendor_three.sh [VERSION]   (default: the version in vendor/README.md, 0.187.0)
#
# Runs `npm pack three@VERSION` in a temporary folder (the npm registry only, nothing is
# installed globally) and copies the ES-module build, the OrbitControls addon and the
# licence.  Since r16x three.module.js imports three.core.js, so both are copied; the
# import map in static/index.html maps "three" and "three/addons/" onto these files.
set -euo pipefail
VERSION="${1:-0.187.0}"
HERE="$(cd "$(dirname "$0")/.." && pwd)"
DEST="$HERE/src/estopmotion/picker/static/vendor"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
(cd "$TMP" && npm pack --silent "three@$VERSION" >/dev/null && tar xzf "three-$VERSION.tgz")
PKG="$TMP/package"
mkdir -p "$DEST/addons/controls"
cp "$PKG/build/three.module.js" "$PKG/build/three.core.js" "$DEST/"
cp "$PKG/examples/jsm/controls/OrbitControls.js" "$DEST/addons/controls/"
cp "$PKG/LICENSE" "$DEST/LICENSE"
cat > "$DEST/README.md" <<TXT
# Vendored three.js $VERSION (MIT, see LICENSE)

From the npm package \`three@$VERSION\`: \`build/three.module.js\`, \`build/three.core.js\` and
\`examples/jsm/controls/OrbitControls.js\` (as \`addons/controls/OrbitControls.js\`), unmodified.
Shipped inside the Python package so the picker works offline.  Refresh with
\`tools/vendor_three.sh VERSION\` (runs \`npm pack\` in a temporary folder and copies these files).
TXT
echo "three@$VERSION vendored into $DEST"
