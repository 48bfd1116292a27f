"""The README's own promises: its test command is the CI's, its hand-written scene plans.

Its Python example runs in tests/test_docs.py with every other doc's."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_commands_match_ci():
    text = README.read_text()
    ci = (README.parent / ".ci" / "run").read_text()
    test_cmd = [ln for ln in re.findall(r"```\n(.*?)```", text, re.S) if "pytest" in ln][0].strip()
    assert test_cmd in ci


def test_readme_scene_written_by_hand_plans():
    """The hand-written scene of the README (no params) is planned and certified, the cup included."""
    import editmp

    block = re.findall(r"```json\n(.*?)```", README.read_text(), re.S)[0]
    scene = editmp.Scene.from_json(block)
    assert not scene.params and "cup" in [b.name for b in scene.obstacles]
    p = editmp.plan(scene)
    assert p.certificate.ok and p.goal_error <= 5e-4
