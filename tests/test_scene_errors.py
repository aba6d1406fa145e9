"""Malformed scenes and impossible parameters: exit code 2 and one line naming file, key, problem."""

import subprocess

import pytest
from helpers import DATA, LOOPGEL

from loopgel.cli.main import main

BASE = (DATA / "scene_errors_base.toml").read_text()

# (name, text appended to / replacing BASE, key expected in the message, words expected)
CASES = [
    ("unknown_top_key", "foo = 1\n" + BASE, "foo", "unknown key"),
    ("bad_toml", BASE + "\n[grid\n", "toml", "not valid TOML"),
    ("no_grid", BASE.replace("[grid]\nelements = [4, 3, 2]\n", ""), "grid", "missing"),
    ("grid_wrong_type", BASE.replace("[4, 3, 2]", '"4x3x2"'), "grid.elements", "three integers"),
    ("grid_zero", BASE.replace("[4, 3, 2]", "[4, 0, 2]"), "grid.elements", ">= 1"),
    ("grid_size_negative", BASE.replace("elements = [4, 3, 2]", "elements = [4, 3, 2]\nsize = -1.0"), "grid.size", "> 0"),
    ("unknown_grid_key", BASE.replace("elements = [4, 3, 2]", "elements = [4, 3, 2]\nspacing = 1"), "grid.spacing", "unknown key"),
    ("material_param_type", BASE.replace("l = 5", 'l = "five"'), "materials.loops.l", "must be a number"),
    ("material_unknown_param", BASE.replace("l = 5", "l = 5\nnu = 0.3"), "materials.loops.nu", "unknown key"),
    ("negative_loop", BASE.replace("l = 5", "l = -1"), "materials.loops.l", ">= 0"),
    ("phi0_above_one", BASE.replace("l = 5", "l = 5\nphi0 = 1.2"), "materials.loops.phi0", "(0, 1)"),
    ("phi0_eff_above_one", BASE.replace("l = 5", "l = 40\nphi0 = 0.2"), "materials.loops.phi0", "< 1"),
    ("K_zero", BASE.replace("l = 5", "l = 5\nK = 0"), "materials.loops.K", "> 0"),
    ("n_below_one", BASE.replace("l = 5", "l = 5\nn = 0.5"), "materials.loops.n", "> 1"),
    ("unknown_material_in_layout", BASE.replace('material = "loops"', 'material = "gold"'), "layout.region[0].material", "unknown material"),
    ("layer_outside_grid", BASE.replace("k = 0\n", "k = 5\n"), "layout.region[0].k", "outside the grid"),
    ("everything_removed", BASE.replace('k = 0\nmaterial = "loops"', 'material = "void"'), "layout", "every element is removed"),
    ("pattern_wrong_rows", BASE + '\n[[layout.region]]\npattern = ["LL"]\nlegend = { L = "loops" }\n', "layout.region[1].pattern", "must have 3 rows"),
    ("pattern_unknown_char", BASE + '\n[[layout.region]]\npattern = ["LLLL", "LLLL", "LLXL"]\nlegend = { L = "loops" }\n', "layout.region[1].pattern", "not in the legend"),
    ("T_out_of_range", BASE.replace("T = 15.0", "T = 500.0"), "protocol.step[0].T", "<= 100"),
    ("initial_enum", BASE.replace("T_init = 30.0", 'T_init = 30.0\ninitial = "hot"'), "protocol.initial", "must be one of"),
    ("force_without_effect", BASE.replace("T = 15.0", "T = 15.0\nforce = 1.0"), "protocol.step[0].force", "effects.force is false"),
    ("empty_node_set", BASE + '\n[[boundary.fix]]\nnodes = { i = 2, j = 1, k = 1 }\n[[boundary.fix]]\nnodes = { i = [9, 9] }\n', "boundary.fix[1].nodes.i", "outside the grid"),
    ("empty_node_set_in_hole", BASE.replace('material = "loops"\n', 'material = "loops"\n[[layout.region]]\ni = 3\nmaterial = "void"\n') + '\n[[boundary.fix]]\nnodes = { i = 4 }\n', "boundary.fix[0].nodes", "empty node set"),
    ("bad_dofs", BASE + '\n[[boundary.fix]]\nnodes = "x_min"\ndofs = ["w"]\n', "boundary.fix[0].dofs", "'x', 'y', 'z'"),
    ("bad_face", BASE + '\n[[boundary.fix]]\nnodes = "left"\n', "boundary.fix[0].nodes", "unknown face"),
    ("effects_type", BASE + "\n[effects]\nloops = 1\n", "effects.loops", "true or false"),
    ("kinetics_without_dynamics", BASE + "\n[effects]\nkinetics = true\n", "effects.kinetics", "need dynamics"),
    ("solver_enum", BASE + '\n[solver.fem]\nlinear = "cholesky"\n', "solver.fem.linear", "must be one of"),
    ("fem_degree", BASE + "\n[solver.fem]\ndegree = 3\n", "solver.fem.degree", "one of 1, 2"),
    ("relax_bool", BASE + "\n[solver.stepping]\nrelax = 1\n", "solver.stepping.relax", "true or false"),
    ("force_missing_sets", BASE + "\n[effects]\nforce = true\n", "boundary.force", "no force set"),
    ("rupture_needs_rate", BASE.replace("T = 15.0", 'T = 15.0\nuntil = "rupture"'), "protocol.step[0].force_rate", "force_rate > 0"),
]


@pytest.mark.parametrize("name,text,key,words", CASES, ids=[c[0] for c in CASES])
def test_malformed_scene_exits_2_with_one_line(tmp_path, capsys, name, text, key, words):
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    assert main(["check", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert str(p) in err and f": {key}: " in err and words in err, err


def test_base_scene_is_valid(tmp_path, capsys):
    p = tmp_path / "ok.toml"
    p.write_text(BASE)
    assert main(["check", str(p)]) == 0


def test_missing_file_and_subprocess_exit_code(tmp_path):
    r = subprocess.run([LOOPGEL, "check", str(tmp_path / "nope.toml")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "nope.toml: file: cannot be read" in r.stderr and len(r.stderr.strip().splitlines()) == 1
