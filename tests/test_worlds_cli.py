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


# --- hardening: each bad input is one UserError line, nothing written, before any work --------------------

def _fail(*args: str) -> str:
    """Run ``minequad mine ARGS``; it must stop with a UserError, whose message is returned."""
    from typer.testing import CliRunner

    from minequad.errors import UserError

    res = CliRunner().invoke(cli.app, ["mine", *args])
    assert isinstance(res.exception, UserError), (res.exception, res.output)
    return str(res.exception)


@pytest.fixture
def no_work(monkeypatch):
    """Generation itself must not start: the mistake is found first."""
    from minequad.worlds import cli as wcli
    from minequad.worlds import mine

    def refuse(*a, **k):
        raise AssertionError("the mine was generated before the mistake was found")

    monkeypatch.setattr(mine, "generate", refuse)
    monkeypatch.setattr(wcli, "gen", refuse, raising=False)  # the CLI's own reference to it


@pytest.mark.parametrize("flag,name,body", [
    ("--topology", "t.csv", b"FROM,TO,LENGTH,NOTES\n2,1,8.8,START\n2,3,30.0,caf\xe9\n"),
    ("--artifacts", "a.yaml", b"artifacts:\n  - type: drill\n    position: [1, 2, 3]  # caf\xe9\n"),
], ids=["topology", "artifacts"])
def test_non_utf8_input(tmp_path, no_work, flag, name, body):
    p = tmp_path / name
    p.write_bytes(body)
    args = ["generate", "--out", str(tmp_path / "o"), flag, str(p)]
    if flag == "--artifacts":
        args += ["--topology", str(NIOSH / "ex_edgelist.csv")]
    msg = _fail(*args)
    assert f"{p}:3: not UTF-8" in msg, msg
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args,words", [
    (["--seed", "-1"], "--seed -1: must be an integer from 0 to 4294967295"),
    (["--seed", str(2**32)], "--seed 4294967296: must be an integer from 0 to 4294967295"),
    (["--length-m", "0"], "--length-m 0: must be more than 20 and at most 5000 m"),
    (["--length-m", "1e9"], "--length-m 1e+09: must be more than 20 and at most 5000 m"),
    (["--set", "n_artifacts=100000"], "n_artifacts: Input should be less than or equal to 200"),
], ids=["seed-negative", "seed-huge", "length-zero", "length-huge", "n-artifacts-huge"])
def test_bad_flag_names_the_flag(tmp_path, no_work, args, words):
    msg = _fail("generate", "--out", str(tmp_path / "o"), *args)
    assert words in msg, msg
    assert "--set 'seed" not in msg and "--set 'length_m" not in msg
    assert not (tmp_path / "o").exists()


def test_help_states_the_bounds():
    from typer.testing import CliRunner

    out = CliRunner().invoke(cli.app, ["mine", "generate", "--help"]).output
    out = " ".join(out.replace("│", " ").split())  # rich's table, as plain words
    assert "0 to 4294967295" in out and "at most 5000 m" in out and "150 drifts" in out


@pytest.mark.parametrize("where,words", [
    ("file", "exists and is not a directory"),
    ("file/sub/m", "is a file, not a directory"),
    ("/proc/minequad-test/m", "cannot write in /proc"),
], ids=["is-file", "under-file", "unwritable"])
def test_bad_out_refused_before_generating(tmp_path, no_work, where, words):
    if where.startswith("/proc") and not Path("/proc/self").exists():
        pytest.skip("needs Linux /proc (an unwritable place even for root)")
    (tmp_path / "file").write_text("not a directory\n")
    out = where if where.startswith("/") else str(tmp_path / where)
    msg = _fail("generate", "--out", out, "--length-m", "60")
    assert msg.startswith(f"--out {out}: ") and words in msg, msg
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]  # no directory, no probe left behind
    assert (tmp_path / "file").read_text() == "not a directory\n"


@pytest.mark.parametrize("rows,where,words", [
    ("2,3,1e9,\n", "3: LENGTH", "more than the 5000 m"),  # 15 GiB of samples before
    ("2,3,3000,\n3,4,2500,\n", "4: LENGTH", "drifts total 5509 m"),  # the total passes the bound
    ("".join(f"{k},{k + 1},1,\n" for k in range(2, 160)), "152: row", "more than 150 drifts"),
], ids=["one-drift", "total", "drift-count"])
def test_topology_size_bounded(tmp_path, no_work, rows, where, words):
    p = tmp_path / "big.csv"
    p.write_text("FROM,TO,LENGTH,NOTES\n2,1,8.8,START\n" + rows)
    msg = _fail("generate", "--out", str(tmp_path / "o"), "--topology", str(p))
    assert f"{p}:{where}: " in msg and words in msg, msg
    assert not (tmp_path / "o").exists()


def test_no_drift_long_enough_for_artifacts(tmp_path):
    p = tmp_path / "short.csv"
    p.write_text("FROM,TO,LENGTH,NOTES\n2,1,8.8,START\n2,3,8.0,\n")
    msg = _fail("generate", "--out", str(tmp_path / "o"), "--topology", str(p), "--set", "n_artifacts=3")
    assert "no drift is long enough for artifacts" in msg and "n_artifacts=0" in msg, msg
    assert not (tmp_path / "o").exists()


def test_topology_with_byte_order_mark(tmp_path):
    from minequad.worlds.topology import read_edgelist

    p = tmp_path / "excel.csv"
    p.write_bytes(b"\xef\xbb\xbf" + GOOD.encode())  # what a spreadsheet's "CSV UTF-8" writes
    topo = read_edgelist(p)
    assert len(topo.edges) == 3 and topo.total_length_m == pytest.approx(63.8)


ART = "artifacts:\n  - type: drill\n    position: [1, 2, 3]\n"


@pytest.mark.parametrize("text,where,words", [
    (ART + "    count: -3\n", "4: artifacts.0.count", "unknown field (known: type, position)"),
    ("count: -3\n" + ART, "1: count", "unknown field"),
    (ART.replace("[1, 2, 3]", "[.nan, 2, 3]"), "3: artifacts.0.position", "finite number"),
    (ART.replace("[1, 2, 3]", "[nan, 2, 3]"), "3: artifacts.0.position", "finite number"),
    (ART.replace("[1, 2, 3]", "[5000, 0, 0]"), "3: artifacts.0.position", "5000 m from the course origin"),
    ("artifacts:\n" + "  - {type: drill, position: [1, 2, 3]}\n" * 201, "1: artifacts", "at most 200 items"),
], ids=["item-count", "top-count", "nan", "nan-word", "far", "too-many"])
def test_bad_artifact_values(tmp_path, no_work, text, where, words):
    p = tmp_path / "arts.yaml"
    p.write_text(text)
    msg = _fail("generate", "--out", str(tmp_path / "o"), "--topology", str(NIOSH / "ex_edgelist.csv"),
                "--artifacts", str(p))
    assert f"{p}:{where}: " in msg and words in msg, msg
    assert not (tmp_path / "o").exists()


def test_mine_json_never_holds_nan(tmp_path):
    from minequad.worlds.mine import Built, write_mine

    built = Built({"artifacts": [{"position": [float("nan"), 0.0, 0.0]}]}, *[None] * 9)
    with pytest.raises(ValueError, match="JSON"):
        write_mine(built, tmp_path / "m")
    assert not (tmp_path / "m").exists()


@pytest.fixture(scope="module")
def tiny_mine(tmp_path_factory) -> Path:
    from minequad.worlds import MineConfig, generate, write_mine

    out = tmp_path_factory.mktemp("tiny") / "m"
    write_mine(generate(MineConfig(seed=1, length_m=60.0, n_artifacts=2)), out)
    return out


def _spoil_meta(d: Path, change) -> None:
    import json

    meta = json.loads((d / "mine.json").read_text())
    change(meta)
    (d / "mine.json").write_text(json.dumps(meta))


@pytest.mark.parametrize("change,words", [
    (lambda m: m.pop("edges"), "mine.json: edges: Field required"),
    (lambda m: m["artifacts"][0].update(position="here"),
     "mine.json: artifacts.0.position: expected [x, y, z]"),
    (lambda m: m["artifacts"][0].update(type="toaster"),
     "mine.json: artifacts.0.type: unknown artifact type 'toaster' "
     "(known: fire_extinguisher, backpack, drill, cell_phone, survivor)"),
], ids=["no-edges", "position-here", "toaster"])
def test_check_reports_bad_mine_json(tiny_mine, tmp_path, monkeypatch, capsys, change, words):
    import shutil

    d = shutil.copytree(tiny_mine, tmp_path / "m")
    _spoil_meta(d, change)
    code, err = _run(monkeypatch, capsys, "check", str(d))
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 1 and len(lines) == 1 and lines[0].startswith("problem: ") and words in lines[0], err


def test_check_reports_truncated_mesh(tiny_mine, tmp_path):
    import shutil

    d = shutil.copytree(tiny_mine, tmp_path / "m")
    data = (d / "mesh.npz").read_bytes()
    (d / "mesh.npz").write_bytes(data[: len(data) // 2])
    msg = _fail("check", str(d))
    assert msg.startswith(f"{d / 'mesh.npz'}: cannot read: "), msg
