"""python -m mixedautonomy_env.demo: the README's first command tells the recovery story on real SUMO."""

from __future__ import annotations

from mixedautonomy_env.demo import main


def test_the_demo_lists_each_fault_once_explains_the_window_and_scores_the_expert(capsys):
    main(["--scenario", "merge_1", "--seed", "0"])
    out = capsys.readouterr().out
    faults = out.split("faults injected (each once):\n")[1].split("\n\n")[0].splitlines()
    assert sum(line.split()[0] == "stall" for line in faults) == 1, faults  # not a start and an end line
    assert "TTR (time to recover) = close - open" in out and "NSR = windows closed before the horizon" in out
    assert "within 10% of the fault-free twin's" in out  # merge_1's own recovery.tolerance
    row = next(line for line in out.splitlines() if line.startswith("  fault_delay_vh "))
    none, expert = (float(x) for x in row.split()[1:3])
    assert none > 0.5 and expert < none, row  # a 30-s stall near capacity costs; the expert wins some back
    assert f"the expert wins back {1 - expert / none:.0%} of it" in out
