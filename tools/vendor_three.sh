#!/usr/bin/env bash
# Refresh the three.js files the landmark picker and report.html's 3D viewer ship
# (src/estopmotion/picker/static/vendor/; the viewer inlines them into the report).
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
mkdir -p "$DEST/addons/controls" "$DEST/addons/loaders" "$DEST/addons/utils"
cp "$PKG/build/three.module.js" "$PKG/build/three.core.js" "$DEST/"
cp "$PKG/examples/jsm/controls/OrbitControls.js" "$DEST/addons/controls/"
# GLTFLoader (the report's viewer, the Node loader test) and the two helpers it imports
cp "$PKG/examples/jsm/loaders/GLTFLoader.js" "$DEST/addons/loaders/"
cp "$PKG/examples/jsm/utils/BufferGeometryUtils.js" "$PKG/examples/jsm/utils/SkeletonUtils.js" "$DEST/addons/utils/"
cp "$PKG/LICENSE" "$DEST/LICENSE"
cat > "$DEST/README.md" <<TXT
# Vendored three.js $VERSION (MIT, see LICENSE)

From the npm package \`three@$VERSION\`: \`build/three.module.js\`, \`build/three.core.js\`,
\`examples/jsm/controls/OrbitControls.js\`, \`examples/jsm/loaders/GLTFLoader.js\` and the
\`examples/jsm/utils/\` files it imports (\`BufferGeometryUtils.js\`, \`SkeletonUtils.js\`), as
\`addons/...\`, unmodified.  Shipped inside the Python package so the picker and report.html's
3D viewer (which inlines them) work offline.  Refresh with
\`tools/vendor_three.sh VERSION\` (runs \`npm pack\` in a temporary folder and copies these files).
TXT
echo "three@$VERSION vendored into $DEST"
