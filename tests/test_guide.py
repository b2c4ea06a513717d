"""docs/guide.md's examples run: every ```python block, in order, in one namespace
(and README.md's, after them).

The blocks run from a scratch folder that has the repository's ``diagrams/`` and
``models/`` beside it, after every ```yaml block whose first line names a file
(``# my_scenarios.yaml``) has been written there. Every scenario they load is
shortened (2 simulated seconds, 300 particles) so that the page's runs take
seconds, not minutes; what they print and write is what a user's would be, for
a shorter run.
"""

import json
import re
from pathlib import Path

import pytest

import ijpf_drake.scenario

ROOT = Path(__file__).resolve().parent.parent
GUIDE = ROOT / "docs" / "guide.md"
README = ROOT / "README.md"
SHORTEN = "{duration: 2.0, filter: {n_particles: 300}}"

_FENCE = re.compile(r"^```(\w+)\n(.*?)^```", re.MULTILINE | re.DOTALL)


def guide_blocks(language: str, page: Path = GUIDE) -> list[str]:
    return [body for lang, body in _FENCE.findall(page.read_text()) if lang == language]


def test_the_guide_has_python_examples_and_named_yaml_files():
    assert len(guide_blocks("python")) >= 5
    names = [block.splitlines()[0] for block in guide_blocks("yaml")]
    assert "# my_scenarios.yaml" in names and "# my_object.yaml" in names


def test_the_guides_python_examples_run(tmp_path, monkeypatch, capsys):
    for name in ("diagrams", "models"):
        (tmp_path / name).symlink_to(ROOT / name)
    for block in guide_blocks("yaml"):
        first = block.splitlines()[0]
        if re.fullmatch(r"# [\w.-]+\.yaml", first):
            (tmp_path / first[2:]).write_text(block)
    monkeypatch.chdir(tmp_path)
    load = ijpf_drake.scenario.LoadScenario

    def shortened(**kwargs):
        return ijpf_drake.scenario.ApplyScenarioOverrides(load(**kwargs), SHORTEN)

    monkeypatch.setattr(ijpf_drake.scenario, "LoadScenario", shortened)
    namespace = {"__name__": "guide"}
    blocks = [(GUIDE, index, block) for index, block in enumerate(guide_blocks("python"))]
    blocks += [(README, index, block)
               for index, block in enumerate(guide_blocks("python", README))]
    for page, index, block in blocks:
        where = f"{page.relative_to(ROOT)}, python block {index}"
        try:
            exec(compile(block, where, "exec"), namespace)
        except Exception as error:  # name the block that failed
            pytest.fail(f"{where} raised {error!r}:\n{block}")
    printed = capsys.readouterr().out
    # The Diagram listing names the four systems and the station's ports.
    for name in ("station:", "pom:", "ijpf:", "controller:", "hand.position_measured"):
        assert name in printed
    summary = json.loads((tmp_path / "out" / "my_run" / "summary.json").read_text())
    assert summary["sim_seconds"] == pytest.approx(2.0, abs=0.05)
    assert (tmp_path / "out" / "my_run" / "replay.html").stat().st_size > 0
    for seed in (0, 1):
        assert (tmp_path / "out" / "sweep" / f"seed_{seed}" / "log.npz").is_file()
    assert (tmp_path / "out" / "oval_I" / "summary.json").is_file()  # README's example
    # The user's scenario file was read, with its override on top.
    assert "blue_oval" in printed and "0.03" in printed
