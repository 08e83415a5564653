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
