"""`python -m bench NAME`: the module of that name, else every module whose name holds NAME."""

from __future__ import annotations

from bench.__main__ import main, select

MODULES = ["bench_calibrate", "bench_calibrate_coverage", "bench_cycle", "bench_cycle_cameras", "bench_render",
           "bench_reconstruct", "bench_reconstruct_rendered"]  # fmt: skip


def test_a_name_runs_the_module_of_that_name_only() -> None:
    assert select(MODULES, ["render"]) == ["bench_render"]  # not bench_reconstruct_rendered too
    assert select(MODULES, ["cycle"]) == ["bench_cycle"]
    assert select(MODULES, ["bench_calibrate"]) == ["bench_calibrate"]


def test_a_part_of_names_runs_every_module_holding_it_in_order() -> None:
    assert select(MODULES, ["calibrate_", "rendered"]) == ["bench_calibrate_coverage", "bench_reconstruct_rendered"]
    assert select(MODULES, ["reconstruct_", "render"]) == ["bench_render", "bench_reconstruct_rendered"]
    assert select(MODULES, []) == MODULES


def test_a_name_nothing_matches_is_one_line_and_exit_2(capsys) -> None:
    assert main(["no_such_bench"]) == 2
    assert capsys.readouterr().err == "no benchmark module matches no_such_bench\n"
