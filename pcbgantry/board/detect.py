"""What a board file is (Gerber, Excellon or G-code) and which layer it is, from its content first.

The extension only breaks ties: CAM tools name files freely (``.txt`` drill files, ``.art`` copper,
``.nc`` for both Excellon and G-code), but each format has statements the others never contain.
"""

from __future__ import annotations

import re
from pathlib import Path

from ..errors import InputError
from .layer import KINDS, ROLES

# Gerber's own statements: format and unit, aperture definitions, X2 attributes, D-codes ending
# a block with '*'. None of them occur in Excellon or G-code.
_GERBER_STRONG = re.compile(
    r"%\s*(FS[LTD]?[AI]|MO(MM|IN)|ADD\d|AM[A-Za-z_$.]|LP[DC]|TF\.|SR)|G04 #@! %?TF\.", re.I)
_GERBER_BLOCK = re.compile(r"^(G0?[1-4]\b.*\*|.*D0?[123]\*|G0?4[^\n]*\*|D\d{2,}\*|M02\*)\s*$", re.M)

# Excellon: the header start, tool definitions with a diameter, unit/zero lines, its own words.
_EXCELLON = re.compile(
    r"^(M48\b|M72\b|M71\b|(METRIC|INCH)(,(LZ|TZ|000\.000|00\.0000|0000\.00))*\s*$|;\s*FILE_FORMAT"
    r"|FMAT,\d|T\d+(F\d+S\d+)?C[\d.]+|%\s*$|ICI,|VER,\d)",
    re.M | re.I)

# G-code: words as letter+number; motion and mode words, and comments in ( ) or after ;
_GCODE = re.compile(r"(^|[\s\d])(G0?[0-3]|G17|G2[01]|G9[01](\.1)?|G94|G8[0-9]|M0?[2356]|M30)(?![\d.])", re.M | re.I)
_GCODE_COMMENT = re.compile(r"^\s*(\(.*\)|;.*)\s*$", re.M)

_EXT_KIND = {
    **dict.fromkeys(("gbr", "ger", "gtl", "gbl", "gko", "gm1", "gml", "gto", "gbo", "gts", "gbs",
                     "gtp", "gbp", "art", "pho", "g1", "g2", "cmp", "sol", "gm", "gp1"), "gerber"),
    **dict.fromkeys(("drl", "xln", "exc", "drd", "xnc"), "excellon"),
    **dict.fromkeys(("ngc", "gcode", "gc", "tap", "nc", "cnc"), "gcode"),
}


def kind_from_extension(path: str) -> str | None:
    """The kind a file's extension names ("gerber", "excellon", "gcode"), or None (``.txt``,
    no extension, an unknown one)."""
    return _EXT_KIND.get(Path(path).suffix.lower().lstrip("."))


def looks_like_gerber(text: str) -> bool:
    """True when ``text`` holds Gerber statements (what garbage and other formats lack)."""
    return bool(_GERBER_STRONG.search(text)) or len(_GERBER_BLOCK.findall(text[:65536])) >= 2


def detect_kind(path: str, head_text: str) -> str:
    """"gerber", "excellon" or "gcode" from the file's first few KB; InputError when none fits."""
    text = head_text[:65536]
    ext = Path(path).suffix.lower().lstrip(".")
    gerber = bool(_GERBER_STRONG.search(text))
    gerber_blocks = len(_GERBER_BLOCK.findall(text))
    excellon = len(_EXCELLON.findall(text))
    gcode = len(_GCODE.findall(text))
    if gerber or (gerber_blocks >= 3 and gerber_blocks > gcode):
        return "gerber"
    if excellon and (re.search(r"^M48\b", text, re.M | re.I) or excellon >= 2
                     or _EXT_KIND.get(ext) == "excellon" or not gcode):
        return "excellon"
    if gcode or (_GCODE_COMMENT.search(text) and _EXT_KIND.get(ext) == "gcode"):
        return "gcode"
    if gerber_blocks:
        return "gerber"
    raise InputError("cannot tell what this file is: no Gerber (%FS, %MO, D-codes), Excellon "
                     "(M48, T01C...) or G-code (G0/G1/G21/G90) statements in its first "
                     f"{len(text)} characters", path, None)


_FILE_FUNCTION = re.compile(r"TF\.FileFunction,([^*%\n]*)", re.I)

# name tokens: checked on the lower-cased file name split at non-alphanumerics (and whole).
_NOT_COPPER = re.compile(r"mask|silk|paste|legend|overlay|stencil|courtyard|fab|assembly|"
                         r"adhes|glue|drawing|\.(gt[opsa]|gb[opsa])$", re.I)
_TOP = re.compile(r"(^|[^a-z])(f[._]cu|front|top|primary|cmp|component|l1)([^a-z]|$)|\.gtl$", re.I)
_BOTTOM = re.compile(r"(^|[^a-z])(b[._]cu|back|bottom|bot|secondary|sol|solder)([^a-z]|$)|\.gbl$", re.I)
_OUTLINE = re.compile(r"edge[._]cuts|outline|profile|contour|dimension|(^|[^a-z])(mill|border|"
                      r"boardoutline)([^a-z]|$)|\.(gko|gm1|gml|gm|oln|gbo_outline)$", re.I)
_DRILL = re.compile(r"\.(drl|xln|exc|drd|xnc)$|drill|(^|[^a-z])(pth|npth)([^a-z]|$)", re.I)


def detect_role(path: str, kind: str, text: str) -> str:
    """The layer's role (one of layer.ROLES): copper_top, copper_bottom, outline, drill or other.

    From the X2 ``.FileFunction`` attribute when present (also the ``G04 #@! TF...`` comment form
    of KiCad 4-5 and EAGLE 9), else from common CAD file names.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown kind {kind!r}")
    if kind == "excellon":
        return "drill"
    if kind == "gcode":
        return "other"
    m = _FILE_FUNCTION.search(text[:65536])
    if m:
        fields = [s.strip().lower() for s in m[1].split(",")]
        what = fields[0]
        if what == "copper":
            side = fields[2] if len(fields) > 2 else ""
            return {"top": "copper_top", "bot": "copper_bottom"}.get(side, "other")
        if what == "profile":
            return "outline"
        if what in ("plated", "nonplated"):
            return "drill"
        return "other"
    name = Path(path).name.lower()
    if _OUTLINE.search(name):
        return "outline"
    if _DRILL.search(name):
        return "drill"
    if not _NOT_COPPER.search(name):
        if _TOP.search(name):
            return "copper_top"
        if _BOTTOM.search(name):
            return "copper_bottom"
    return "other"


assert set(("copper_top", "copper_bottom", "outline", "drill", "other")) <= set(ROLES)
