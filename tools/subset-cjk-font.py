#!/usr/bin/env python3
"""Builds assets/fonts/railcal-cjk-subset.otf, the CJK font the workbench falls back to on a
machine without a system CJK font.

It is a subset of Noto Sans CJK SC (SIL Open Font License 1.1, assets/fonts/OFL.txt) that
holds every character of the translation catalogue (assets/i18n/zh-Hans.json, keys and
values), the 3755 common hanzi of GB 2312 level 1 (so that folder names such as 桌面 or
下载 and short notes read too), CJK and full-width punctuation, and the symbols railcal's
English text uses beyond ASCII.

Run it after editing the catalogue (the test `fonts::the_bundled_font_covers_the_catalogue`
fails until then):

    pip install fonttools
    python3 tools/subset-cjk-font.py [/path/to/NotoSansCJK-Regular.ttc]

The default source is Debian's fonts-noto-cjk package; the collection's face 2 is SC.
"""
import json
import pathlib
import sys

from fontTools import subset
from fontTools.ttLib import TTCollection

ROOT = pathlib.Path(__file__).resolve().parent.parent
SOURCE = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "/usr/share/fonts/opentype/noto/NotoSansCJK-Regular.ttc")
OUT = ROOT / "assets" / "fonts" / "railcal-cjk-subset.otf"
SC_FACE = 2


def gb2312_level1():
    chars = set()
    for hi in range(0xB0, 0xD8):
        for lo in range(0xA1, 0xFF):
            try:
                chars.add(bytes([hi, lo]).decode("gb2312"))
            except UnicodeDecodeError:
                pass
    return chars


def main():
    catalogue = json.loads((ROOT / "assets" / "i18n" / "zh-Hans.json").read_text("utf-8"))
    chars = set()
    for en, zh in catalogue.items():
        chars.update(en)
        chars.update(zh)
    chars.update(gb2312_level1())
    ranges = [(0x3000, 0x303F), (0xFF00, 0xFFEF), (0x2000, 0x206F), (0x2190, 0x21FF),
              (0x2200, 0x22FF), (0x0370, 0x03FF), (0x00A0, 0x00FF),
              # The check mark of the Guide's checklist (egui's fonts have none).
              (0x2713, 0x2713)]
    for lo, hi in ranges:
        chars.update(chr(c) for c in range(lo, hi + 1))
    chars = {c for c in chars if ord(c) > 0x7F}

    face = TTCollection(str(SOURCE)).fonts[SC_FACE]
    cmap = face.getBestCmap()
    wanted = sorted(ord(c) for c in chars if ord(c) in cmap)
    missing = sorted(c for c in chars if ord(c) not in cmap and ord(c) >= 0x3400)
    if missing:
        print(f"not in the source font: {''.join(missing)}", file=sys.stderr)
    options = subset.Options()
    options.layout_features = []  # egui shapes no OpenType features
    options.hinting = False
    options.name_IDs = ["*"]
    options.notdef_outline = True
    options.desubroutinize = False
    sub = subset.Subsetter(options)
    sub.populate(unicodes=wanted)
    sub.subset(face)
    # A modified font under the OFL keeps its copyright notice and licence; the family
    # name says it is railcal's subset.
    for rec in face["name"].names:
        if rec.nameID in (1, 4, 16):
            rec.string = "railcal CJK subset (Noto Sans CJK SC)"
        elif rec.nameID == 6:
            rec.string = "railcalCJKSubset-Regular"
    face.save(str(OUT))
    print(f"{OUT.relative_to(ROOT)}: {len(wanted)} characters, {OUT.stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
