#!/usr/bin/env bash
# Refresh the viewer's vendored Leaflet from the npm registry: the built dist files and the licence go into
# service/viewer/static/vendor/leaflet/ (shipped as package data; the page loads nothing from outside).
# Usage: scripts/vendor_leaflet.sh [VERSION]   (default 1.9.4)
set -euo pipefail
cd "$(dirname "$0")/.."
VERSION="${1:-1.9.4}"
DEST=service/viewer/static/vendor/leaflet
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
(cd "$TMP" && npm pack --silent "leaflet@$VERSION" >/dev/null && tar xzf "leaflet-$VERSION.tgz")
mkdir -p "$DEST/images"
cp "$TMP/package/dist/leaflet.js" "$TMP/package/dist/leaflet.css" "$DEST/"
cp "$TMP/package/dist/images/layers.png" "$TMP/package/dist/images/layers-2x.png" "$DEST/images/"
cp "$TMP/package/LICENSE" "$DEST/LICENSE"
echo "vendored leaflet $VERSION into $DEST" >&2
