"""`bench batch`'s figures from its runs: medians per worker count, rates and the speed-up."""

from __future__ import annotations

import pytest

from tracker.bench.batch import markdown, rates


def test_rates_take_the_median_run_and_the_speed_up_over_one_worker() -> None:
    def run(workers: int, seconds: float) -> dict:
        return {"workers": workers, "seconds": seconds, "recordings": 6, "frames": 120, "start_s": 2.0,
                "warm_up_s": 5.0, "load_average": 1.5}

    runs = [run(1, 60.0), run(2, 40.0), run(2, 30.0), run(1, 90.0), run(1, 70.0), run(2, 35.0)]
    one, two = rates(runs, (1, 2), render_processes=2, cores=2)
    assert one["seconds"] == 70.0 and two["seconds"] == 35.0
    assert one["recordings_per_min"] == pytest.approx(6 / 70 * 60)
    assert two["frames_per_s"] == pytest.approx(120 / 35)
    assert (one["speedup"], two["speedup"]) == (1.0, pytest.approx(2.0))
    assert (one["render_processes"], two["render_processes"]) == (2, 1)
    table = markdown({"frames_per_recording": 20, "rounds": 3, "cores": 2, "search_method": "icp",
                      "rows": [one, two]})
    assert "| 2 | 1 | 35.0 | 10.3 | 3.4 | 2.00x | 2.0 | 5.0 | 1.5 |" in table
