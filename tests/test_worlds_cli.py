"""Bad input to `minequad mine generate`: exit 2 and one line naming file, line and field."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from minequad import cli

NIOSH = Path(__file__).resolve().parents[1] / "assets" / "mines" / "niosh"


def _run(monkeypatch, capsys, *args: str) -> tuple[int, str]:
    monkeypatch.setattr(sys, "argv", ["minequad", "mine", *args])
    with pytest.raises(SystemExit) as e:
        cli.main()
    return e.value.code, capsys.readouterr().err


GOOD = "FROM,TO,LENGTH,NOTES\n2,1,8.8,START\n2,3,30.0,\n3,4,25.0,\n"


@pytest.mark.parametrize("text,line,field,words", [
    ("FROM,TO,LEN\n2,1,8.8\n", 1, "header", "expected FROM,TO,LENGTH,NOTES"),
    (GOOD + "4,x,10,\n", 5, "TO", "unknown node"),
    (GOOD + "4,0,10,\n", 5, "TO", "unknown node"),
    (GOOD + "4,5,-3,\n", 5, "LENGTH", "positive"),
    (GOOD + "4,5,abc,\n", 5, "LENGTH", "not a number"),
    (GOOD + "3,2,12,\n", 5, "FROM,TO", "duplicate edge"),
    (GOOD + "7,8,20,\n", 5, "FROM", "disconnected"),
    (GOOD + "4,5,20,floor=lava\n", 5, "NOTES", "unknown floor type"),
    ("FROM,TO,LENGTH,NOTES\n3,4,10,\n", 2, "FROM", "node 1"),
])
def test_bad_topology(tmp_path, monkeypatch, capsys, text, line, field, words):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    code, err = _run(monkeypatch, capsys, "generate", "--out", str(tmp_path / "o"), "--topology", str(p))
    assert code == 2
    msg = " ".join(err.split())
    assert f"{p.name}:{line}: {field}" in msg.replace(str(p.parent) + "/", "") and words in msg, msg
    assert "Traceback" not in err and not (tmp_path / "o").exists()


@pytest.mark.parametrize("text,line,field", [
    ("artifacts:\n  - type: backpack\n    position: [1, 2, 3]\n  - type: toaster\n    position: [1, 2, 3]\n",
     4, "artifacts.1.type"),
    ("artifacts:\n  - type: drill\n    position: [1, 2]\n", 3, "artifacts.0.position"),
    ("artifacts:\n  - type: drill\n    position: [1, b, 3]\n", 3, "artifacts.0.position"),
    ("artifacts: [\n", 2, "invalid YAML"),
])
def test_bad_artifacts(tmp_path, monkeypatch, capsys, text, line, field):
    p = tmp_path / "arts.yaml"
    p.write_text(text)
    code, err = _run(monkeypatch, capsys, "generate", "--out", str(tmp_path / "o"),
                     "--topology", str(NIOSH / "ex_edgelist.csv"), "--artifacts", str(p))
    assert code == 2
    msg = " ".join(err.split())
    assert f"arts.yaml:{line}: {field}" in msg, msg
    assert "Traceback" not in err


def test_unknown_preset_and_missing_file(tmp_path, monkeypatch, capsys):
    code, err = _run(monkeypatch, capsys, "generate", "--out", str(tmp_path / "o"), "--preset", "moon")
    assert code == 2 and "--preset" in err
    code, err = _run(monkeypatch, capsys, "generate", "--out", str(tmp_path / "o"),
                     "--topology", str(tmp_path / "nope.csv"))
    assert code == 2 and "no such file" in " ".join(err.split())


def test_check_reports_missing_mine(tmp_path, monkeypatch, capsys):
    code, err = _run(monkeypatch, capsys, "check", str(tmp_path))
    assert code == 2 and "mine.json" in err


def test_presets_resolve():
    from minequad.worlds.mine import MineConfig, load_preset, preset_names

    names = preset_names()
    assert {"niosh-ex", "niosh-sr", "small"} <= set(names)
    for n in names:
        topo, arts, cfg = load_preset(n)
        assert topo is None or topo.is_file()
        assert arts is None or arts.is_file()
        MineConfig(**cfg)


def test_generate_small_preset_via_cli(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["minequad", "mine", "generate", "--out", str(tmp_path / "m"),
                                      "--preset", "small", "--set", "n_artifacts=5", "--set", "length_m=150"])
    with pytest.raises(SystemExit) as e:
        cli.main()
    assert e.value.code in (0, None)
    for f in ("mine.json", "mesh.npz", "world.xml", "mine_config.yaml"):
        assert (tmp_path / "m" / f).is_file()
    import json
    meta = json.loads((tmp_path / "m" / "mine.json").read_text())
    assert len(meta["artifacts"]) == 5 and meta["config"]["voxel_m"] == 0.45
