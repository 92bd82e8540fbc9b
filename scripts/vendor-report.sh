#!/usr/bin/env bash
# Fetches the report's third-party files pinned in src/tools/report/vendor/VENDOR.toml from
# the npm registry, checks each tarball's integrity (sha512, as npm records it), and writes
# the file and its licence into src/tools/report/vendor/. Run it after changing a pin, then
# put the printed sha256 into VENDOR.toml.
set -euo pipefail
cd "$(dirname "$0")/.."
dir=src/tools/report/vendor
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3 - "$dir/VENDOR.toml" > "$tmp/list" <<'PY'
import sys, tomllib
for p in tomllib.load(open(sys.argv[1], "rb"))["package"]:
    print(p["tarball"], p["integrity"], p["file"], p["vendored"], p["licence_file"])
PY
while read -r url integrity file vendored licence; do
  curl -fsSL "$url" -o "$tmp/pkg.tgz"
  got="sha512-$(openssl dgst -sha512 -binary "$tmp/pkg.tgz" | base64 -w0)"
  [ "$got" = "$integrity" ] || { echo "$url: integrity $got, expected $integrity" >&2; exit 1; }
  rm -rf "$tmp/x" && mkdir "$tmp/x" && tar xzf "$tmp/pkg.tgz" -C "$tmp/x"
  grep -v '^//# sourceMappingURL=' "$tmp/x/$file" > "$dir/$vendored"
  for l in LICENSE LICENSE.md LICENSE.txt; do
    [ -f "$tmp/x/package/$l" ] && cp "$tmp/x/package/$l" "$dir/$licence" && break
  done
  echo "$vendored sha256 $(sha256sum "$dir/$vendored" | cut -d' ' -f1)"
done < "$tmp/list"
