#!/usr/bin/env bash
# Builds a Debian package of railcal from a built binary, with dpkg-deb alone (no debhelper,
# no fakeroot: dpkg-deb --root-owner-group makes every file root's).
#
#   cargo build --locked --profile dist && packaging/deb.sh
#       -> target/debian/railcal_VERSION-1_ARCH.deb
#   packaging/deb.sh --binary target/debug/railcal --out DIR --fast     (CI: a quick check)
#
# Everything the package says about itself comes from Cargo.toml (through `cargo metadata`):
# name, version and license from [package]; maintainer, section, extended-description and
# recommends from [package.metadata.deb] (cargo-deb's keys), and synopsis there too (the
# package's one-line description, under 80 characters as Debian asks, where [package]'s
# description is longer).
# Depends is what dpkg-shlibdeps finds the binary linked against; the libraries the
# workbench's window loads at run time are the Recommends. The binary itself writes its
# manual pages and shell completions, so they always match its command line.
#
# Contents: /usr/bin/railcal; the desktop entry and icons (SVG and 256x256 PNG, named as
# the window's app id); man pages (gzip -9n); bash, zsh and fish completions;
# /usr/share/doc/railcal with the copyright, the file formats and their JSON Schemas.
set -euo pipefail

repo="$(cd "$(dirname "$0")/.." && pwd)"
binary="$repo/target/dist/railcal"
out="$repo/target/debian"
compression=(-Zxz)
while [ $# -gt 0 ]; do
    case "$1" in
        --binary) binary="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        --fast) compression=(-Zgzip -z1); shift ;;
        -h|--help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0 ;;
        *) echo "deb.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done
if [ ! -x "$binary" ]; then
    echo "deb.sh: no binary at $binary: build it first (cargo build --locked --profile dist)" >&2
    exit 2
fi
for tool in dpkg-deb dpkg-shlibdeps python3 gzip; do
    command -v "$tool" >/dev/null || { echo "deb.sh: $tool is needed" >&2; exit 2; }
done

# The package's fields, from Cargo.toml.
fields="$(cd "$repo" && cargo metadata --no-deps --format-version 1 --offline | python3 -c '
import json, sys
pkg = next(p for p in json.load(sys.stdin)["packages"] if p["name"] == "railcal")
deb = (pkg.get("metadata") or {}).get("deb") or {}
def line(key, value):
    if not value or "\n" in value:
        sys.exit(f"deb.sh: Cargo.toml gives no one-line {key}")
    print(f"{key}={value}")
line("name", pkg["name"])
line("version", pkg["version"])
line("license", pkg["license"])
for key in ("maintainer", "section", "recommends", "synopsis"):
    line(key, deb.get(key, ""))
# The extended description: one paragraph, folded into control-file lines below.
text = " ".join(deb.get("extended-description", "").split())
if not text:
    sys.exit("deb.sh: Cargo.toml gives no [package.metadata.deb] extended-description")
print(f"extended={text}")
')"
field() { sed -n "s/^$1=//p" <<<"$fields"; }
name="$(field name)"
version="$(field version)"
arch="$(dpkg --print-architecture)"
if ! "$binary" --version | grep -qx "$name $version"; then
    echo "deb.sh: $binary says \"$("$binary" --version)\", Cargo.toml $name $version: rebuild it" >&2
    exit 2
fi

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
root="$work/debian/$name"
mkdir -p "$root/DEBIAN"
install -Dm755 "$binary" "$root/usr/bin/$name"
install -Dm644 "$repo/assets/railcal.desktop" "$root/usr/share/applications/$name.desktop"
install -Dm644 "$repo/assets/railcal.svg" "$root/usr/share/icons/hicolor/scalable/apps/$name.svg"
install -Dm644 "$repo/assets/railcal.png" "$root/usr/share/icons/hicolor/256x256/apps/$name.png"
mkdir -p "$root/usr/share/man/man1"
"$root/usr/bin/$name" man --out-dir "$root/usr/share/man/man1" 2>/dev/null
gzip -9n "$root"/usr/share/man/man1/*.1
"$root/usr/bin/$name" completions bash >"$work/bash"
"$root/usr/bin/$name" completions zsh >"$work/zsh"
"$root/usr/bin/$name" completions fish >"$work/fish"
install -Dm644 "$work/bash" "$root/usr/share/bash-completion/completions/$name"
install -Dm644 "$work/zsh" "$root/usr/share/zsh/vendor-completions/_$name"
install -Dm644 "$work/fish" "$root/usr/share/fish/vendor_completions.d/$name.fish"
doc="$root/usr/share/doc/$name"
install -Dm644 "$repo/docs/formats.md" "$doc/formats.md"
for schema in "$repo"/docs/schema/*.schema.json; do
    install -Dm644 "$schema" "$doc/schema/$(basename "$schema")"
done
# Dated by the last commit (reproducible; the build time where there is no git history).
when="$(git -C "$repo" log -1 --format=%cD 2>/dev/null || date -R)"
cat >"$doc/copyright" <<EOF
Format: https://www.debian.org/doc/packaging-manuals/copyright-format/1.0/
Upstream-Name: $name
Source: the railcal repository

Files: *
Copyright: $(date -d "$when" +%Y) the railcal authors
License: $(field license)
 Dual-licensed: use it under the terms of either license. On Debian systems the full
 text of the Apache License 2.0 is in /usr/share/common-licenses/Apache-2.0.
EOF

cat >"$work/changelog" <<EOF
$name ($version-1) unstable; urgency=medium

  * railcal $version, packaged from the repository by packaging/deb.sh.

 -- $(field maintainer)  $when
EOF
gzip -9nc "$work/changelog" >"$doc/changelog.Debian.gz"
chmod 644 "$doc/changelog.Debian.gz"

# Depends: the shared libraries the binary links (dpkg-shlibdeps reads debian/control).
printf 'Source: %s\n\nPackage: %s\nArchitecture: any\n' "$name" "$name" >"$work/debian/control"
# (dpkg 1.21 warns that the binary is not in its package's directory even when it is, in
# debian/NAME beside DEBIAN: that one warning is dropped.)
depends="$(cd "$work" && dpkg-shlibdeps -O -e "debian/$name/usr/bin/$name" 2>"$work/shlibdeps.err" |
    sed -n 's/^shlibs:Depends=//p')"
grep -v "should already be installed in their package's directory" "$work/shlibdeps.err" >&2 || true
if [ -z "$depends" ]; then
    echo "deb.sh: dpkg-shlibdeps found no dependency of $binary" >&2
    exit 1
fi

# The extended description, folded to control-file continuation lines of at most 79.
extended="$(field extended | fold -s -w 78 | sed 's/ *$//; s/^/ /')"
cat >"$root/DEBIAN/control" <<EOF
Package: $name
Version: $version-1
Architecture: $arch
Maintainer: $(field maintainer)
Installed-Size: $(du -sk --exclude=DEBIAN "$root" | cut -f1)
Depends: $depends
Recommends: $(field recommends)
Section: $(field section)
Priority: optional
Description: $(field synopsis)
$extended
EOF

mkdir -p "$out"
deb="$out/${name}_${version}-1_${arch}.deb"
dpkg-deb --root-owner-group "${compression[@]}" --build "$root" "$deb" >/dev/null
echo "$deb"
