"""bench/RESULTS.md carries the numbers of the CSVs its tables name, and nothing else."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "RESULTS.md"


def test_every_table_is_its_csv():
    result = subprocess.run([sys.executable, "bench/eval_table.py", "--results", str(RESULTS),
                             "--check"], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_every_table_is_generated_and_every_csv_exists():
    text = RESULTS.read_text()
    prose = re.sub(r"<!-- table: .*? -->\n.*?<!-- /table -->", "", text, flags=re.DOTALL)
    # a table row outside the markers would be a number no script regenerates
    outside = [line for line in prose.splitlines() if re.fullmatch(r"\|.*\|", line)]
    assert not outside, outside
    for source in re.findall(r"<!-- table: (.*?) -->", text):
        for path in re.findall(r"bench/eval/[\w.+-]+\.csv", source):
            assert (ROOT / path).is_file(), path


def test_eval_tables_compare_with_the_papers_run_of_the_same_env_and_obstacles(tmp_path):
    # GNN-ODE success at N = 8 in the paper: seq DubinsCar 97.9 (rebuttal table),
    # DoubleIntegrator 100.0; branch DoubleIntegrator 100.0 without obstacles, 97.5 with 8
    runs = {"di-0": ("di", ",0", {"seq": "100.0", "branch": "100.0"}),
            "di-8": ("di", ",8", {"seq": "100.0", "branch": "97.5"}),
            "dubins-no-column": ("dubins", None, {"seq": "97.9", "branch": "100.0"})}
    for name, (env, obstacles, paper) in runs.items():
        header = "spec,env,n,planner,success_rate_mean" + (",obstacles" if obstacles else "")
        rows = [f"{spec},{env},8,gnn-ode,0.5{obstacles or ''}" for spec in paper]
        (tmp_path / f"{name}.csv").write_text("\n".join([header, *rows]) + "\n")
        result = subprocess.run([sys.executable, "bench/eval_table.py", str(tmp_path /
                                 f"{name}.csv")], cwd=ROOT, capture_output=True, text=True)
        assert result.returncode == 0, result.stderr
        for spec, value in paper.items():
            assert f"| {spec} | 8 | 50.0 / {value} |" in result.stdout, (name, result.stdout)
