"""Nothing read from a folder or sent to a child process runs code (issue 24): the gallery's run
store, the study's point records and the renderer's jobs are data (JSON + numeric arrays, a
sha256 per entry), and an entry that is a crafted pickle, a damaged file or a bit-flipped one
is never executed or trusted: it is solved again after one warning line."""

from __future__ import annotations

import io
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from loopgel.compare.gallery.runs import Runner, RunStore, load, run_from_data, run_to_data
from loopgel.core.datafile import DataFileError, pack, unpack


class _Plant:
    """Unpickling this creates a folder: the proof that a pickle ran code."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


def _flip(data: bytes, at: int) -> bytes:
    b = bytearray(data)
    b[at] ^= 0x01
    return bytes(b)


def _rewritten(data: bytes, change) -> bytes:
    """The same npz with one array changed and everything else (the stored checksum too) kept:
    a well-formed zip whose content no longer matches its sha256."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def test_datafile_round_trip_and_refusals(tmp_path):
    data = pack({"a": [1, 2.5, float("nan")], "b": "text"}, {"x": np.arange(6.0).reshape(2, 3)})
    head, arrays = unpack(data)
    assert head["b"] == "text" and np.isnan(head["a"][2])
    np.testing.assert_array_equal(arrays["x"], np.arange(6.0).reshape(2, 3))
    marker = tmp_path / "ran"
    spoiled = {
        "pickle": pickle.dumps(_Plant(marker)),
        "truncated": data[: len(data) // 2],
        "empty": b"",
        "bit_flip": _flip(data, len(data) // 2),
        "array_changed": _rewritten(data, lambda a: a.__setitem__("x", a["x"] + 1e-12)),
        "header_changed": _rewritten(data, lambda a: a.__setitem__(
            "__header__", np.frombuffer(a["__header__"].tobytes().replace(b"text", b"tExt"), np.uint8))),
        "checksum_removed": _rewritten(data, lambda a: a.pop("__sha256__")),
        "object_array": _rewritten(data, lambda a: a.__setitem__("x", np.array([_Plant(marker)], dtype=object))),
    }
    for name, bad in spoiled.items():
        with pytest.raises(DataFileError):
            unpack(bad)
        assert not marker.exists(), name
    with pytest.raises(TypeError):
        pack({}, {"o": np.array([object()], dtype=object)})


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """A gallery store holding one finished quick gLSM solve of Fig. 4's homogeneous gel."""
    folder = tmp_path_factory.mktemp("store") / "runs"
    scene = load("fig4_homogeneous")
    first = Runner(True, ("glsm",), log=None, store=RunStore(folder)).run("glsm", scene)
    assert first.ok
    (entry,) = folder.glob("*.npz")
    return folder, scene, first, entry.read_bytes()


def test_a_stored_run_reads_back_as_the_same_solution(stored):
    _, scene, first, data = stored
    again = run_from_data(data, "glsm", scene)
    assert len(again.sol.snapshots) == len(first.sol.snapshots)
    for a, b in zip(again.sol.snapshots, first.sol.snapshots):
        np.testing.assert_array_equal(a.x, b.x)
        assert sorted(a.fields) == sorted(b.fields)
        for k in a.fields:
            np.testing.assert_array_equal(a.fields[k], b.fields[k])
    assert [r.to_dict() for r in again.sol.records] == json.loads(json.dumps([r.to_dict() for r in first.sol.records]))
    assert run_to_data(again) == data  # a second write gives the same bytes
    with pytest.raises(DataFileError, match="another variant or scene"):
        run_from_data(data, "fem1", scene)


@pytest.mark.parametrize("how", ["pickle", "bit_flip", "array_changed", "truncated", "not_a_file"])
def test_a_planted_or_damaged_gallery_entry_is_never_run_or_trusted(tmp_path, stored, how, capfd):
    folder, scene, first, data = stored
    store = RunStore(tmp_path / "runs")
    settings = {**Runner(True, ("glsm",)).settings("glsm", scene)[1]}
    p = store.path("glsm", scene, settings)
    p.parent.mkdir(parents=True)
    marker = tmp_path / "code-ran"
    if how == "pickle":
        p.write_bytes(pickle.dumps(_Plant(marker)))
    elif how == "bit_flip":
        p.write_bytes(_flip(data, len(data) // 2))
    elif how == "array_changed":  # a valid zip whose positions were moved: the checksum fails
        p.write_bytes(_rewritten(data, lambda a: a.__setitem__("s1_x", a["s1_x"] * 1.5)))
    elif how == "truncated":
        p.write_bytes(data[:1000])
    else:
        os.mkfifo(p)  # a FIFO is never opened (it would block)
    r = Runner(True, ("glsm",), log=None, store=store, resume=True).run("glsm", scene)
    assert not marker.exists()
    assert r.ok and not r.reused  # solved again ...
    np.testing.assert_array_equal(r.x, first.x)  # ... to the true state
    err = capfd.readouterr().err
    if how != "not_a_file":
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "stored run not used, solving again" in lines[0], err
        assert run_from_data(p.read_bytes(), "glsm", scene).ok  # replaced by the new solve


def test_a_planted_or_damaged_study_record_is_run_again(tmp_path):
    from loopgel.compare.study import Point, read_record, write_record

    pt = Point(solver="glsm")
    rec = {"point": {}, "key": pt.key(), "label": pt.label(), "times": [{"wall_s": 1.0, "load1": 0.5}]}
    f = tmp_path / f"{pt.key()}.json"
    write_record(f, rec)
    assert read_record(f, pt) == rec and not list(tmp_path.glob(".*tmp*"))
    good = f.read_text()
    marker = tmp_path / "code-ran"
    cases = {
        "truncated": good[: len(good) // 2],
        "not_json": "\x00\x01",
        "pickle": pickle.dumps(_Plant(marker)),
        "changed": good.replace('"wall_s": 1.0', '"wall_s": 0.001'),
        "old_format": json.dumps(rec),
        "other_point": json.dumps({"schema": "loopgel.study-record/1", "record": {**rec, "key": "x"}}),
        "nested": "[" * 100000,
    }
    for name, text in cases.items():
        f.write_bytes(text if isinstance(text, bytes) else text.encode())
        said = []
        assert read_record(f, pt, warn=said.append) is None, name
        assert len(said) == 1 and "record not used, running the point again" in said[0], (name, said)
    assert not marker.exists()


def test_render_jobs_are_data_and_the_worker_refuses_a_pickle(tmp_path):
    from loopgel.compare.render import jobs_from_data, jobs_to_data

    x, c = np.random.default_rng(0).random((8, 3)), np.arange(8)[None, :]
    jobs = [(x, c, {"cell_scalars": np.array([0.3]), "title": "t", "clim": (0.0, 1.0),
                    "overlay": (x + 1, c), "categories": ["a"], "size": (64, 48)})]
    (x2, c2, kw), = jobs_from_data(jobs_to_data(jobs))
    np.testing.assert_array_equal(x2, x)
    np.testing.assert_array_equal(kw["overlay"][0], x + 1)
    assert kw["clim"] == (0.0, 1.0) and kw["size"] == (64, 48) and kw["title"] == "t"
    marker = tmp_path / "code-ran"
    r = subprocess.run([sys.executable, "-m", "loopgel.compare.render"], input=pickle.dumps(_Plant(marker)),
                       capture_output=True, timeout=120)
    assert r.returncode != 0 and not marker.exists()
    assert b"DataFileError" in r.stderr
