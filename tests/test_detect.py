"""File kind and layer role from content (and names), and the ``board.read`` dispatcher."""

from __future__ import annotations

import pytest

from conftest import corpus_file
from pcbgantry.board import read
from pcbgantry.board.detect import detect_kind, detect_role, looks_like_gerber
from pcbgantry.board.layer import ROLES
from pcbgantry.errors import InputError

KICAD_TOP = "%TF.FileFunction,Copper,L1,Top*%\n%FSLAX46Y46*%\n%MOMM*%\n%ADD10C,1*%\nD10*\nX0Y0D03*\nM02*\n"
EAGLE_BOTTOM = ("G04 EAGLE Gerber X2 export*\nG04 #@! %TF.FileFunction,Copper,L2,Bot,Mixed*%\n"
                "%FSLAX34Y34*%\n%MOMM*%\nM02*\n")
LEGACY_GERBER = "G04 old style*\nG70*\nG90*\nD10*\nX100Y100D02*\nX200Y100D01*\nM02*\n"
EXCELLON = "M48\nMETRIC,TZ\nT01C0.800\n%\nT01\nX10.0Y10.0\nM30\n"
EXCELLON_NO_HEADER = "T1C0.035\nINCH\nT1\nX01000Y01000\nM30\n"
GCODE = "( pcb2gcode )\nG21\nG90\nG0 Z2\nG1 X10 Y10 F200\nM5\nM2\n"
GCODE_SEMI = "; FlatCAM\nG20\nG00 X1 Y1\nG01 Z-0.1 F10\n"


@pytest.mark.parametrize("text,kind", [
    (KICAD_TOP, "gerber"), (EAGLE_BOTTOM, "gerber"), (LEGACY_GERBER, "gerber"),
    (EXCELLON, "excellon"), (EXCELLON_NO_HEADER, "excellon"), (GCODE, "gcode"), (GCODE_SEMI, "gcode"),
])
def test_kind_from_content_not_extension(text, kind):
    # a misleading extension does not win over the content
    for name in ("board.txt", "board.gbr", "board.nc", "board"):
        assert detect_kind(name, text) == kind, name


def test_unknown_kind_raises_with_path():
    with pytest.raises(InputError, match="cannot tell") as e:
        detect_kind("notes.txt", "Dear diary,\ntoday I etched a board.\n")
    assert e.value.path == "notes.txt"


def test_looks_like_gerber():
    assert looks_like_gerber(KICAD_TOP) and looks_like_gerber(EAGLE_BOTTOM) and looks_like_gerber(LEGACY_GERBER)
    assert not looks_like_gerber(EXCELLON) and not looks_like_gerber(GCODE) and not looks_like_gerber("hello")


@pytest.mark.parametrize("text,role", [
    (KICAD_TOP, "copper_top"),
    (EAGLE_BOTTOM, "copper_bottom"),
    ("G04 #@! TF.FileFunction,Profile,NP*\n%FSLAX46Y46*%\n", "outline"),
    ("%TF.FileFunction,Soldermask,Top*%\n", "other"),
    ("%TF.FileFunction,Copper,L3,Inr*%\n", "other"),
    ("%TF.FileFunction,Plated,1,2,PTH*%\n", "drill"),
])
def test_role_from_x2_file_function(text, role):
    # the attribute wins over a name that says otherwise
    assert detect_role("something-B_Cu.gbr", "gerber", text) == role


@pytest.mark.parametrize("name,role", [
    ("board-F_Cu.gbr", "copper_top"), ("board-F.Cu.gbr", "copper_top"), ("board.GTL", "copper_top"),
    ("mainboard_Top.gbr", "copper_top"), ("controller.top.gbr", "copper_top"), ("l1_primary.art", "copper_top"),
    ("board-B_Cu.gbr", "copper_bottom"), ("board.gbl", "copper_bottom"), ("controller.bottom.gbr", "copper_bottom"),
    ("l4_secondary.art", "copper_bottom"),
    ("board-Edge_Cuts.gbr", "outline"), ("board-Edge.Cuts.gbr", "outline"), ("combined.GKO", "outline"),
    ("board.gm1", "outline"), ("profile.gbr", "outline"), ("mainboard_BoardOutline.gbr", "outline"),
    ("board-F_Mask.gbr", "other"), ("board-F_SilkS.gbr", "other"), ("top_paste.gbr", "other"),
    ("board.gbr", "other"),
])
def test_role_from_common_names(name, role):
    assert detect_role(name, "gerber", "%FSLAX46Y46*%\n%MOMM*%\n") == role
    assert role in ROLES


def test_drill_and_gcode_roles():
    assert detect_role("anything.txt", "excellon", EXCELLON) == "drill"
    assert detect_role("x.ngc", "gcode", GCODE) == "other"


# ------------------------------------------------------------------ the corpus, kind and role

CORPUS_EXPECT = {
    "allegro/l1_primary.art": ("gerber", "copper_top"),
    "allegro/l4_secondary.art": ("gerber", "copper_bottom"),
    "allegro/ncdrill-1-4.drl": ("excellon", "drill"),
    "arduino-shield/arduino-shield-B_Cu.gbr": ("gerber", "copper_bottom"),
    "arduino-shield/arduino-shield-Edge_Cuts.gbr": ("gerber", "outline"),
    "arduino-shield/arduino-shield.drl": ("excellon", "drill"),
    "arduino-shield/arduino-shield_drill.ngc": ("gcode", "other"),
    "diptrace/mainboard_Top.gbr": ("gerber", "copper_top"),
    "diptrace/mainboard_BoardOutline.gbr": ("gerber", "outline"),
    "diptrace/mainboard.drl": ("excellon", "drill"),
    "eagle-newer/copper_top.gbr": ("gerber", "copper_top"),
    "eagle-newer/copper_bottom.gbr": ("gerber", "copper_bottom"),
    "eagle-newer/profile.gbr": ("gerber", "outline"),
    "eagle-newer/drills.xln": ("excellon", "drill"),
    "fritzing/combined.gtl": ("gerber", "copper_top"),
    "fritzing/combined.gbl": ("gerber", "copper_bottom"),
    "fritzing/combined.GKO": ("gerber", "outline"),
    "fritzing/combined.txt": ("excellon", "drill"),
    "geda/controller.top.gbr": ("gerber", "copper_top"),
    "geda/controller.bottom.gbr": ("gerber", "copper_bottom"),
    "geda/controller.plated-drill.cnc": ("excellon", "drill"),
    "kicad-older/chibi_2024-F.Cu.gbr": ("gerber", "copper_top"),
    "kicad-older/chibi_2024-B.Cu.gbr": ("gerber", "copper_bottom"),
    "kicad-older/chibi_2024-Edge.Cuts.gbr": ("gerber", "outline"),
    "kicad-older/chibi_2024.drl": ("excellon", "drill"),
    "kroneum/kroneum-F.Cu.gbr": ("gerber", "copper_top"),
    "kroneum/kroneum-Edge.Cuts.gbr": ("gerber", "outline"),
    "kroneum/kroneum-PTH.drl": ("excellon", "drill"),
    "kroneum/isolation.nc": ("gcode", "other"),
    "kroneum/holes.nc": ("gcode", "other"),
    "pcb-rnd/power-art.gtl": ("gerber", "copper_top"),
    "pcb-rnd/power-art.gbl": ("gerber", "copper_bottom"),
    "pcb-rnd/power-art.gko": ("gerber", "outline"),
    "pcb-rnd/power-art.xln": ("excellon", "drill"),
    "pcb2gcode-D1MiniGSR/D1MiniGSR-F_Cu.gbr": ("gerber", "copper_top"),
    "pcb2gcode-D1MiniGSR/D1MiniGSR-Edge_Cuts.gbr": ("gerber", "outline"),
    "pcb2gcode-D1MiniGSR/D1MiniGSR-PTH.drl": ("excellon", "drill"),
    "pcb2gcode-D1MiniGSR/expected-drill.ngc": ("gcode", "other"),
    "pcb2gcode-multivibrator/multivibrator-B.Cu.gbr": ("gerber", "copper_bottom"),
    "pcb2gcode-multivibrator/multivibrator.drl": ("excellon", "drill"),
    "pcb2gcode-multivibrator/expected-milldrill.ngc": ("gcode", "other"),
}


@pytest.mark.parametrize("rel", sorted(CORPUS_EXPECT))
def test_corpus_kinds_and_roles(rel):
    p = corpus_file(rel)
    head = p.read_bytes()[:65536].decode("utf-8", errors="replace")
    kind, role = CORPUS_EXPECT[rel]
    assert detect_kind(str(p), head) == kind
    assert detect_role(str(p), kind, head) == role


# ----------------------------------------------------------------------------- board.read


def test_read_dispatches_gerber_and_sets_role(tmp_path):
    p = tmp_path / "whatever.txt"
    p.write_text(KICAD_TOP)
    layer = read(str(p))
    assert layer.kind == "gerber" and layer.role == "copper_top" and layer.n_flashes == 1


def test_read_kind_override_and_errors(tmp_path):
    p = tmp_path / "a.gbr"
    p.write_text(KICAD_TOP)
    with pytest.raises(InputError, match="no such file") as e:
        read(str(tmp_path / "missing.gbr"))
    assert e.value.path.endswith("missing.gbr")
    with pytest.raises(InputError, match="unknown kind"):
        read(str(p), kind="pdf")
    junk = tmp_path / "junk.gbr"
    junk.write_text("just words, nothing else\n")
    with pytest.raises(InputError, match="cannot tell"):
        read(str(junk))
    with pytest.raises(InputError, match="not a Gerber file"):
        read(str(junk), kind="gerber")


def test_read_gerber_backend_passes_through(tmp_path):
    p = tmp_path / "a.gbr"
    p.write_text(KICAD_TOP)
    assert read(str(p), gerber_backend="pygerber").backend == "pygerber"


def test_read_dispatches_excellon_and_gcode():
    drl = corpus_file("kicad-older/chibi_2024.drl")
    layer = read(str(drl))
    assert layer.kind == "excellon" and layer.role == "drill" and len(layer.holes) > 0
    ngc = corpus_file("kroneum/holes.nc")
    prog = read(str(ngc))
    assert not hasattr(prog, "dark")


def test_corpus_present():
    assert corpus_file("kicad-older").is_dir()
