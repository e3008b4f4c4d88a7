"""``status --json`` on a real store, and the shell completion scripts of all three programs
run by a real bash."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from odocal.coordinator.cli import main
from odocal.coordinator.store import Store


def test_status_json_is_one_document_of_campaigns_and_robots(tmp_path, capsys) -> None:
    path = tmp_path / "odocal.sqlite"
    with Store(path) as s:
        s.create_campaign("c-1", "lab", {"speed_mm_s": 50})
        for rid in ("A", "B"):
            s.add_robot("c-1", rid)
            for k in range(2):
                s.plan_run(f"c-1.{rid}.baseline.linear.ccw.0{k}", "c-1", rid, "baseline",
                           "linear", "ccw", k)  # fmt: skip
        s.start_run("c-1.A.baseline.linear.ccw.00", None)
        s.complete_run("c-1.A.baseline.linear.ccw.00", b"\x81\xa1a\x01")
        s.set_robot_status("c-1", "B", "failed", "agent not on the bus for 60 s")
    assert main(["status", "--json", "--store", str(path)]) == 0
    doc = json.loads(capsys.readouterr().out)
    (camp,) = doc["campaigns"]
    assert (camp["id"], camp["fleet"], camp["config"]) == ("c-1", "lab", {"speed_mm_s": 50})
    assert (camp["runs_total"], camp["runs_completed"]) == (4, 1)
    robots = {r["robot_id"]: r for r in camp["robots"]}
    assert robots["A"]["runs_completed"] == 1 and robots["B"]["status"] == "failed"
    assert robots["B"]["reason"] == "agent not on the bus for 60 s"
    assert main(["status", "--json", "--store", str(tmp_path / "none.sqlite")]) == 2


@pytest.mark.skipif(shutil.which("bash") is None, reason="no bash here")
@pytest.mark.parametrize(
    "prog, words, expected",
    [
        ("odocal.coordinator.cli", ["odocal-coordinator", "pl"], {"plan"}),
        ("odocal.coordinator.cli", ["odocal-coordinator", "run-fleet", "--hands"], {"--hands-off"}),
        ("odocal.coordinator.cli", ["odocal-coordinator", "plan", "--estimator", ""],
         {"joint", "seed", "umbmark"}),
        ("odocal.agent.cli", ["odocal-agent", "--list"], {"--list-ports", "--listen"}),
        ("odocal.simswarm.cli", ["odocal-sim", "sc"], {"scenarios"}),
    ],
)  # fmt: skip
def test_bash_completes_commands_options_and_choices(tmp_path, prog, words, expected) -> None:
    script = subprocess.run([sys.executable, "-m", prog, "--print-completion", "bash"],
                            capture_output=True, text=True, check=True).stdout  # fmt: skip
    (tmp_path / "c.bash").write_text(script)
    func = script.split("complete -o bashdefault -F ")[1].split()[0]
    quoted = " ".join(f"'{w}'" for w in words)
    probe = (f"source {tmp_path / 'c.bash'}; COMP_WORDS=({quoted}); COMP_CWORD={len(words) - 1}; "
             f'{func}; printf "%s\\n" "${{COMPREPLY[@]}}"')  # fmt: skip
    got = subprocess.run(["bash", "-c", probe], capture_output=True, text=True, check=True)
    assert set(got.stdout.split()) == expected, got
