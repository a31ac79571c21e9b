"""fleet eval traces every contact: when, which robot, what it was doing, what it touched."""

from __future__ import annotations

import csv
import re
from pathlib import Path

from tests.conftest import SCENARIOS, run_fleet

CONTACT = re.compile(r"^\d+\.\ds (r\d) \((leader|follower):[a-z-]+\) (post|box|wall|robot) .*\d\.\d{3} m$")


def test_each_contact_is_listed_with_its_cause(tmp_path: Path) -> None:
    """The paper's protected shell alone brushes shell_post's post (the reason the safety filter
    exists); the default fleet does not touch it."""
    out = tmp_path / "e"
    r = run_fleet("eval", str(SCENARIOS / "shell_post.toml"), "--variant", "paper", "--variant", "default",
                  "--no-artifacts", "--out", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    rows = {row["variant"]: row for row in csv.DictReader((out / "results.csv").read_text().splitlines())}
    paper = rows["paper"]["contacts"].split("; ")
    assert len(paper) == int(rows["paper"]["collisions"]) > 0  # one line per contact episode the world counted
    assert all(CONTACT.match(c) for c in paper), paper
    assert all(" r1 (follower:" in c and ") post (" in c for c in paper), paper  # the follower, on the post
    assert rows["default"]["contacts"] == "" and rows["default"]["collisions"] == "0"
    report = (out / "report.md").read_text()
    assert f"Contacts ({len(paper)} in 1 runs), by behaviour: follower:" in report
    assert f"- paper shell_post: {paper[0]}" in report
