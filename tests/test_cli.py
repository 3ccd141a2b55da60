"""The `orbitsight` command: user errors end in one clear line and exit status 2."""

import json

import pytest

from orbitsight.catalog.loader import TEMPLATE_DIR
from orbitsight.cli import main


def test_templates_lists_the_catalog(capsys):
    assert main(["templates"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 6 and out[0].startswith("1 oru_box: 6 parts, 11 keypoints")


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d["parts"][0].update(primitive="prism"), "unknown primitive 'prism'"),
        (lambda d: d["keypoints"].append(dict(d["keypoints"][0])), "duplicate keypoint"),
        (lambda d: d["keypoints"].reverse(), "keypoint"),
    ],
)
def test_bad_template_file_is_one_line(tmp_path, capsys, edit, message):
    data = json.loads((TEMPLATE_DIR / "oru_box.json").read_text())
    edit(data)
    path = tmp_path / "oru_box.json"
    path.write_text(json.dumps(data))
    assert main(["templates", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"orbitsight: error: {path}")
    assert message in err[0]


def test_missing_template_file(tmp_path, capsys):
    assert main(["templates", str(tmp_path / "none.json")]) == 2
    assert "none.json" in capsys.readouterr().err


def test_run_names_a_missing_recording(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope"), "--out", str(tmp_path / "res")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope: no such recording folder" in err[0]
    assert not (tmp_path / "res").exists()


def test_generate_says_when_fewer_objects_move_than_asked(tmp_path, capsys):
    out = tmp_path / "rec"
    assert main(["generate", "--out", str(out), "--frames", "1", "--seed", "1",
                 "--size", "160x120", "--moving", "40", "--quiet"]) == 0
    scene = json.loads((out / "gt" / "scene.json").read_text())
    moving = sum(any(o["velocity_world"]) for o in (*scene["targets"], *scene["obstacles"]))
    assert 0 < moving < 40
    err = capsys.readouterr().err
    assert f"orbitsight: note: {out}: {moving} objects move, not 40 (only free-floating" in err
