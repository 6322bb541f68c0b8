"""uav-landing-bench: both backends fly the same scenario in one process and are compared."""

import re

import pytest

from uav_landing import bench


@pytest.mark.slow
def test_bench_flies_each_backend_and_prints_its_row(capsys):
    # interpreted: compiling IPOPT's solvers too would cost CI minutes on an empty cache
    assert bench.main(["--backends", "fatrop", "ipopt", "--repeat", "1", "--no-jit"]) == 0
    out = capsys.readouterr().out
    header = out.splitlines()[0]
    assert header.startswith("scenario paper:") and "BLASFEO" in header
    rows = {m.group(1): m for m in re.finditer(
        r"^(fatrop|ipopt)\s+([\d.]+)ms\s+([\d.]+)ms\s+([\d.]+)ms\s+(\d+) \(\s*(\d+)\).*landed ([\d.]+) s\s+([\d.]+)x",
        out, re.M)}
    assert set(rows) == {"fatrop", "ipopt"}, out
    for m in rows.values():
        median, p95, worst = (float(m.group(i)) for i in (2, 3, 4))
        assert 0 < median <= p95 <= worst
        assert int(m.group(5)) > 0
        assert float(m.group(7)) < 2.5  # the paper's time
    assert float(rows["ipopt"].group(8)) == 1.0
    # the same formulation and warm starts: both land at the same time
    assert rows["fatrop"].group(7) == rows["ipopt"].group(7)
