"""Black-box probe: bad inputs and injected faults against the command line, the database and the
operator link, as an attacker on the radio network or a careless user would try them; prints one
JSON object last.

Each input counts as handled cleanly when the command exits non-zero within its time limit
with an ``error:`` line (``mine check``: ``problem:``), no traceback, and leaves every file as
it was (nothing created, nothing changed). Each fault counts as survived when the node goes on
serving afterwards with nothing lost.
The same catalogue runs against this checkout and against the code of an earlier commit (the
baseline, default the main branch the hardening issue was filed against), each in a fresh
sandbox, so the figures compare like with like.

    python benchmarks/probe.py [--baseline-commit 098fa18] [--only db,operator,mine]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CLI = "import sys; from minequad.cli import main; sys.argv[0] = 'minequad'; main()"


@dataclass
class Case:
    name: str
    group: str
    argv: list[str] | None = None  # a CLI input
    script: str | None = None  # a fault or a network input: Python that prints OK last when it held
    prepare: str = ""  # Python run in the sandbox before the case (files the case needs)
    timeout_s: float = 30.0

    @property
    def kind(self) -> str:
        return "input" if self.argv is not None else "fault"


# ---------------------------------------------------------------- the sandbox every case starts from
SETUP = """
from pathlib import Path
from minequad.db import keys
keys.generate(["robot1", "robot2", "basestation"], Path("keys"))
Path("r1.yaml").write_text("node_id: robot1\\npath: r1.sqlite\\nkeys_dir: keys/robot1\\n"
                           "link: {kind: always}\\n")
Path("base.yaml").write_text("node_id: basestation\\npath: base.sqlite\\nkeys_dir: keys/basestation\\n"
                             "link: {kind: always}\\n")
"""

DB = ["db"]
R1 = ["-c", "r1.yaml"]


# a small mine (about a second to make) for the cases that damage one
SMALL_MINE = ("import json, subprocess, sys\n"
              f"subprocess.run([sys.executable, '-c', {CLI!r}, 'mine', 'generate', '--length-m', '60', "
              "'--set', 'n_artifacts=1', '--out', 'm'], check=True, capture_output=True)\n")


def _mine_cases() -> list[Case]:
    edges = "FROM,TO,LENGTH,NOTES\n1,2,20,\n2,3,15,\n"
    return [
        Case("mine generate --seed -1", "mine", ["mine", "generate", "--seed", "-1", "--out", "m"]),
        Case("mine generate --length-m 0", "mine", ["mine", "generate", "--length-m", "0", "--out", "m"]),
        Case("mine generate --length-m 1e9", "mine", ["mine", "generate", "--length-m", "1e9", "--out", "m"],
             timeout_s=60),
        Case("mine generate --out an existing file", "mine", ["mine", "generate", "--out", "afile"],
             prepare="open('afile', 'w').write('mine')\n"),
        Case("mine generate --out under a file", "mine", ["mine", "generate", "--out", "afile/m"],
             prepare="open('afile', 'w').write('mine')\n"),
        Case("mine generate: non-UTF-8 topology", "mine",
             ["mine", "generate", "--topology", "t.csv", "--out", "m"],
             prepare="open('t.csv', 'wb').write(b'FROM,TO,LENGTH,NOTES\\n1,2,20,caf\\xe9\\n')\n"),
        Case("mine generate: a 1e9 m drift listed", "mine",
             ["mine", "generate", "--topology", "t.csv", "--out", "m"],
             prepare="open('t.csv', 'w').write('FROM,TO,LENGTH,NOTES\\n1,2,1e9,\\n')\n", timeout_s=60),
        Case("mine generate: artifact count -3", "mine",
             ["mine", "generate", "--topology", "t.csv", "--artifacts", "a.yaml", "--out", "m"],
             prepare=f"open('t.csv', 'w').write({edges!r})\n"
                     "open('a.yaml', 'w').write("
                     "'artifacts:\\n  - {type: survivor, position: [10, 0, 0], count: -3}\\n')\n"),
        Case("mine generate: artifact at NaN", "mine",
             ["mine", "generate", "--topology", "t.csv", "--artifacts", "a.yaml", "--out", "m"],
             prepare=f"open('t.csv', 'w').write({edges!r})\n"
                     "open('a.yaml', 'w').write("
                     "'artifacts:\\n  - {type: survivor, position: [.nan, 0, 0]}\\n')\n"),
        Case("mine check: mine.json without edges", "mine", ["mine", "check", "m"],
             prepare=SMALL_MINE + "d = json.load(open('m/mine.json')); d.pop('edges')\n"
                                  "json.dump(d, open('m/mine.json', 'w'))\n", timeout_s=60),
        Case("mine check: an artifact of type toaster", "mine", ["mine", "check", "m"],
             prepare=SMALL_MINE + "d = json.load(open('m/mine.json'))\n"
                                  "d['artifacts'][0]['type'] = 'toaster'\n"
                                  "json.dump(d, open('m/mine.json', 'w'))\n", timeout_s=60),
        Case("mine check: a truncated mesh.npz", "mine", ["mine", "check", "m"],
             prepare=SMALL_MINE + "b = open('m/mesh.npz', 'rb').read()\n"
                                  "open('m/mesh.npz', 'wb').write(b[:999])\n",
             timeout_s=60),
    ]


def catalogue(only: set[str]) -> list[Case]:
    cases = [
        # ------------------------------------------------ database command line
        Case("db put --feature ''", "db", [*DB, "put", *R1, "--feature", "", "--data", "x"]),
        Case("db put 300-character feature", "db", [*DB, "put", *R1, "--feature", "f" * 300, "--data", "x"]),
        Case("db put 70,000-character key", "db", [*DB, "put", *R1, "--feature", "f", "--key", "k" * 70_000,
                                                  "--data", "x"]),
        Case("db put --dtype 1 --data 'not json'", "db", [*DB, "put", *R1, "--feature", "f", "--dtype", "1",
                                                         "--data", "not json"]),
        Case("db put --endpoint notanendpoint", "db", [*DB, "put", *R1, "--feature", "f", "--data", "x",
                                                      "--endpoint", "notanendpoint"]),
        Case("db serve --set server.bind=garbage", "db", [*DB, "serve", *R1, "--set", "server.bind=garbage"]),
        Case("db sync from a peer that is not there", "db",
             [*DB, "sync", *R1, "--peer", "basestation", "--endpoint", "tcp://127.0.0.1:1",
              "--set", "channel.timeout_s=0.3", "--set", "channel.retries=1"]),
        Case("db list on a 0-byte file", "db", [*DB, "list", *R1],
             prepare="open('r1.sqlite', 'wb').close()\n"),
        Case("db get on a missing store", "db", [*DB, "get", *R1, "0123456789ab"]),
        # ------------------------------------------------ database faults
        Case("bit rot in the newest row, then write", "db", script="""
            import sqlite3
            from minequad.db import Database
            db = Database("s.sqlite", "robot1"); db.put("s", b"v1"); new = db.put("s", b"v2"); db.close()
            con = sqlite3.connect("s.sqlite")
            (raw,), = con.execute("SELECT raw FROM rows WHERE hash=?", (new.hash,))
            raw = bytearray(raw)
            raw[len(raw) // 2] ^= 1
            con.execute("UPDATE rows SET raw=? WHERE hash=?", (bytes(raw), new.hash))
            con.commit()
            con.close()
            db = Database("s.sqlite", "robot1")
            row = db.put("s", b"v3")  # today's: UNIQUE constraint failed
            assert row.version == 3, f"version {row.version} reused"
            print("OK")
        """),
        Case("a second writer on a served store", "db", script="""
            from minequad.db.config import DatabaseConfig
            from minequad.db.node import DatabaseNode
            from minequad.db import Database
            from minequad.errors import UserError
            cfg = DatabaseConfig(node_id="robot1", path="r1.sqlite", keys_dir="keys/robot1")
            node = DatabaseNode(cfg).start()
            node.db.put("s", b"a")
            try:
                other = Database("r1.sqlite", "robot1")
            except UserError:
                print("OK")  # refused in one line
            else:
                other.put("s", b"b")  # both allocate seq 2: the server's next write fails
                try:
                    node.db.put("s", b"c")
                    print("OK")
                except Exception as e:
                    print("FAIL", type(e).__name__)
            finally:
                node.close()
        """),
        Case("an ack over the wire for a row nobody holds", "db", script="""
            from pathlib import Path
            from minequad.db import Channel, Database
            from minequad.db.config import DatabaseConfig
            from minequad.db.keys import load
            from minequad.db.node import DatabaseNode
            from minequad.db.protocol import RemoteError
            from minequad.db.row import make_row
            base = DatabaseNode(DatabaseConfig(node_id="basestation", path="base.sqlite",
                                               keys_dir="keys/basestation")).start()
            k, ring = load(Path("keys/basestation"), "basestation")
            ch = Channel(Database(None, "basestation"), "basestation", base.server.endpoint, k,
                         ring.public("basestation"))
            h = bytes.fromhex("0123456789ab")
            try:
                ch.put([make_row("basestation", "ack", h.hex(), 1, 4, 255, 1.0, h, ack=True)])
                print("FAIL accepted")
            except RemoteError:
                print("OK")
            finally:
                ch.close(); base.close()
        """),
        Case("a teammate relays a row it invented for a third node's table", "db", script="""
            from minequad.db.config import DatabaseConfig
            from minequad.db.node import DatabaseNode
            from minequad.db.row import make_row
            always = {"kind": "always"}
            r1 = DatabaseNode(DatabaseConfig(node_id="robot1", path="r1.sqlite", keys_dir="keys/robot1",
                                             link=always)).start()
            base = DatabaseNode(DatabaseConfig(node_id="basestation", path="base.sqlite",
                                               keys_dir="keys/basestation", link=always)).start()
            try:
                forged = make_row("robot2", "artifact", "x", 1, 1, 200, 1.0, b'{"type": "survivor"}')
                r1.db.insert([forged])  # robot1 is authenticated, and malicious: its own store
                base.add_peer("robot1", r1.server.endpoint)
                base.tick(1.0)
                print("FAIL stored it" if base.db.has(forged.hash) else "OK")
            finally:
                base.close(); r1.close()
        """),
        # ------------------------------------------------ operator link
        Case("deeply nested JSON before authentication, then STOP", "operator", script="""
            import json, socket
            from minequad.exploration.state_machine import StateMachine
            from minequad.operator import OperatorClient, OperatorConfig, OperatorNode
            T = "0123456789abcdef0123456789abcdef"
            node = OperatorNode("robot1", StateMachine(60.0), None, OperatorConfig(token=T))
            s = socket.create_connection(node.server.address, timeout=3); s.makefile("rb").readline()
            s.sendall(b"[" * 32000 + b"]" * 32000 + b"\\n"); s.close()
            import threading, time
            stop = threading.Event()
            threading.Thread(target=node.serve, args=(stop,), daemon=True).start()
            try:
                with OperatorClient(node.endpoint, T, timeout_s=3.0) as c:
                    c.go(); c.stop()
                print("OK")
            except Exception as e:
                print("FAIL", type(e).__name__, e)
            finally:
                stop.set(); node.close()
        """),
        Case("20 handshakes held open from one address", "operator", script="""
            import json, socket, threading
            from minequad.exploration.state_machine import StateMachine
            from minequad.operator import OperatorClient, OperatorConfig, OperatorNode
            T = "0123456789abcdef0123456789abcdef"
            node = OperatorNode("robot1", StateMachine(60.0), None, OperatorConfig(token=T))
            held = []
            for _ in range(20):
                s = socket.socket(); s.bind(("127.0.0.2", 0)); s.connect(node.server.address); held.append(s)
            stop = threading.Event()
            threading.Thread(target=node.serve, args=(stop,), daemon=True).start()
            try:
                with OperatorClient(node.endpoint, T, timeout_s=3.0) as c:
                    c.estop()
                print("OK")
            except Exception as e:
                print("FAIL", type(e).__name__, e)
            finally:
                stop.set(); node.close()
        """),
    ]
    cases += _mine_cases()
    return [c for c in cases if c.group in only]


# ---------------------------------------------------------------- running a case
def snapshot(d: Path) -> dict[str, str]:
    out = {}
    for p in sorted(d.rglob("*")):
        if p.is_file():
            out[str(p.relative_to(d))] = hashlib.blake2b(p.read_bytes(), digest_size=8).hexdigest()
    return out


def run_case(case: Case, src: Path, setup_dir: Path) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        box = Path(tmp) / "box"
        shutil.copytree(setup_dir, box)
        env = dict(os.environ, PYTHONPATH=str(src), MUJOCO_GL="egl")
        if case.prepare:  # the same inputs for every version: made by this checkout
            subprocess.run([sys.executable, "-c", case.prepare], cwd=box, check=True,
                           env=dict(env, PYTHONPATH=str(ROOT / "src")))
        before = snapshot(box)
        t0 = time.perf_counter()
        code = [sys.executable, "-c", CLI, *case.argv] if case.argv is not None else \
            [sys.executable, "-c", textwrap.dedent(case.script)]
        try:
            p = subprocess.run(code, cwd=box, env=env, capture_output=True, text=True, timeout=case.timeout_s)
            rc, out, printed = p.returncode, p.stdout + p.stderr, p.stdout
        except subprocess.TimeoutExpired:
            rc, out, printed = None, f"hang: no exit in {case.timeout_s:g} s", ""
        after = snapshot(box)
    seconds = time.perf_counter() - t0
    if case.argv is not None:
        why = ("hang" if rc is None else "exit 0 (accepted)" if rc == 0 else "traceback" if "Traceback" in out
               else "no error line" if "error:" not in out and "problem:" not in out
               else "files changed" if before != after else "")
    else:
        last = printed.strip().splitlines()[-1] if printed.strip() else ""
        crash = out.strip().splitlines()[-1] if out.strip() else ""
        held = rc == 0 and last == "OK"
        why = "" if held else "hang" if rc is None else (last or crash)[:160] or f"exit {rc}"
    return {"clean": not why, "why": why, "seconds": round(seconds, 2),
            "said": next((ln.strip()[:160] for ln in out.splitlines() if "error:" in ln or "problem:" in ln),
                         ""),
            "tail": out.strip()[-300:] if why else ""}


def run_all(cases: list[Case], src: Path) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        setup = Path(tmp) / "setup"
        setup.mkdir()
        subprocess.run([sys.executable, "-c", SETUP], cwd=setup, check=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT / "src")))
        return {c.name: run_case(c, src, setup) for c in cases}


def baseline_src(commit: str, into: Path) -> Path:
    # the whole tree: the package finds configs/, sim/ and assets/ beside src/
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", commit], capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=tar.stdout, check=True)
    return into / "src"


def summary(results: dict, cases: list[Case], prefix: str = "") -> dict:
    kinds = {c.name: c.kind for c in cases}
    inputs = [r for n, r in results.items() if kinds[n] == "input"]
    faults = [r for n, r in results.items() if kinds[n] == "fault"]
    return {f"{prefix}inputs_tried": len(inputs),
            f"{prefix}handled_cleanly": sum(r["clean"] for r in inputs),
            f"{prefix}faults_injected": len(faults),
            f"{prefix}faults_survived": sum(r["clean"] for r in faults)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline-commit", default="098fa18",
                    help="the code to compare with (none: this checkout only)")
    ap.add_argument("--only", default="db,operator,mine", help="comma-separated groups")
    args = ap.parse_args()
    cases = catalogue(set(args.only.split(",")))
    ours = run_all(cases, ROOT / "src")
    out: dict = {"benchmark": "probe", **summary(ours, cases)}
    base = None
    if args.baseline_commit != "none":
        with tempfile.TemporaryDirectory() as tmp:
            base = run_all(cases, baseline_src(args.baseline_commit, Path(tmp)))
        out.update(summary(base, cases, "baseline_"), baseline_commit=args.baseline_commit)
    for name, r in ours.items():
        mark = "ok  " if r["clean"] else "FAIL"
        was = "" if base is None else f"   (baseline: {'ok' if base[name]['clean'] else base[name]['why']})"
        print(f"{mark} {name}: {r['why'] or r['said']}{was}", file=sys.stderr)
    out["not_clean"] = {n: r["why"] for n, r in ours.items() if not r["clean"]}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
