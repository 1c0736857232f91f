"""Every ```python block and every ```sh command of the README and docs/ runs as written.

Python blocks run from a folder holding the examples; a block preceded by an HTML comment
starting ``<!-- not run`` is left out (the comment says why and which test covers it instead).

Shell commands run through the CLI in order, one temporary folder per document holding a copy of
``examples/`` and ``prompts/``, so a command can use what an earlier one wrote (``reproduce
out/...png``). Generation runs on the demo model (``sq2img demo-model``: ``$SQ2IMG_MODEL`` and
``$SQ2IMG_CONTROLNET``, as a user without weights would) and is made small: ``--size 64x64
--steps 2`` appended to ``render`` and ``edit``, ``size`` and ``steps`` set in the copied sweep,
the demo model's second ControlNet for ``seg``, ``normal`` and ``edges`` units, ``--threads 1``
for ``decompose``; a single-file ``--model FILE.safetensors`` is the demo model written as one file,
its configs given by ``--model-config``. Each command must exit 0 (or its documented status); commands that cannot run
here are in :data:`SKIPPED`, each with its reason.
"""

import glob
import re
import shlex
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.M | re.S)
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)
SAME_AS = re.compile(r"^<!-- the file (\S+) -->$")  # the block that follows is that file, whole

# Commands that cannot run in the tests: a pattern searched in the command (comment stripped) -> why.
SKIPPED = {
    r"^make ": "installs system packages and a venv; .ci/run runs `make test` itself",
    r"^pip install ": "installs packages; the tests run where they are installed",
    r"^\. \.venv/bin/activate$": "a shell builtin; the tests run in the venv",
    r"^sq2img app ": "a web server that runs until stopped (tests/test_app.py, tests/test_app_browser.py)",
    r"--engine ray --ray-address auto": "needs a running Ray cluster (tests/test_batch.py joins one)",
    r"--lora owner/|--lora some-user/": "a hub LoRA id, and the tests are offline (tests/test_model_loading.py)",
    r"--condition seg=my/seg-controlnet": "a hub ControlNet id, and the tests are offline (test_multi_controlnet.py)",
    r"--model .?(~/models/dreamshaper_8|juggernautXL)\.safetensors": (
        "a community checkpoint in the user's home folder, or an SDXL one; the README's "
        "dreamshaper_8.safetensors runs (a single file of the demo model)"
    ),
    r"--model saved_controlnet_pipeline/": "a saved ControlNet pipeline folder (tests/test_model_loading.py)",
    r"^sq2img render moved\.sq\.json --carry-from": (
        "stands for an edited copy of a scene whose image has the original scene beside it (tests/test_carry.py)"
    ),
}
DOCUMENTED_STATUS = {  # command -> exit status, for commands the docs show failing
    "sq2img validate --physical --strict-physics examples/physics/corner_lifted.sq.json": 2,
}
TINY = ["--size", "64x64", "--steps", "2"]
GENERATING = ("render", "edit")  # commands that take --size and --steps
EXTRA_CONDITIONS = ("seg", "normal", "edges")  # drawn with the demo model's second ControlNet


def python_blocks():
    """``(document name:line, code)`` of each runnable python block."""
    blocks = []
    for document in DOCUMENTS:
        text = document.read_text(encoding="utf-8")
        for match in BLOCK.finditer(text):
            before = text[: match.start()].rstrip().splitlines()
            if before and before[-1].startswith("<!-- not run"):
                continue
            line = text.count("\n", 0, match.start()) + 2
            blocks.append((f"{document.relative_to(ROOT)}:{line}", match.group(1)))
    return blocks


def fenced_blocks(document):
    """``(line, language, text, the comment line before it)`` of each fenced block of ``document``."""
    text = document.read_text(encoding="utf-8")
    blocks = []
    for match in FENCE.finditer(text):
        before = text[: match.start()].rstrip().splitlines()
        line = text.count("\n", 0, match.start()) + 2
        blocks.append((line, match.group(1), match.group(2), before[-1] if before else ""))
    return blocks


def shell_commands(document):
    """``(line, argv)`` of each command of the ```sh blocks of ``document``, in order: ``\\``
    continuations joined, comments dropped."""
    commands = []
    for first, language, text, _ in fenced_blocks(document):
        if language != "sh":
            continue
        pending, start = "", None
        for number, line in enumerate(text.splitlines(), start=first):
            start = number if not pending else start
            if line.endswith("\\"):
                pending += line[:-1] + " "
                continue
            argv = shlex.split(pending + line, comments=True)
            pending = ""
            if argv:
                commands.append((start, argv))
    return commands


def skip_reason(argv):
    """Why the command ``argv`` is not run (from :data:`SKIPPED`), or None."""
    command = shlex.join(argv)
    return next((reason for pattern, reason in SKIPPED.items() if re.search(pattern, command)), None)


def documents_with_commands():
    return [document for document in DOCUMENTS if shell_commands(document)]


def test_the_documents_have_python_blocks():
    assert any(place.startswith("README.md") for place, _ in python_blocks())


@pytest.mark.parametrize(("place", "code"), python_blocks(), ids=[place for place, _ in python_blocks()])
def test_python_block_runs(place, code, tmp_path, monkeypatch, single_torch_thread):
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, place, "exec"), {"__name__": "__docs__"})


def test_commands_are_in_sh_blocks():
    """A command shown in another kind of block would not be run here."""
    for document in DOCUMENTS:
        for line, language, text, _ in fenced_blocks(document):
            if language != "sh":
                starts = [row for row in text.splitlines() if row.startswith("sq2img ")]
                assert not starts, f"{document.name}:{line}: put `{starts[0]}` in a ```sh block"


def test_every_skip_names_a_command():
    commands = [shlex.join(argv) for document in DOCUMENTS for _, argv in shell_commands(document)]
    for pattern in SKIPPED:
        assert any(re.search(pattern, command) for command in commands), f"no command matches {pattern!r}"
    for command in DOCUMENTED_STATUS:
        assert command in commands, f"no document shows `{command}`"


def test_blocks_shown_as_files_are_those_files():
    """A block after ``<!-- the file examples/X -->`` is that shipped file, whole."""
    shown = 0
    for document in DOCUMENTS:
        for line, _, text, before in fenced_blocks(document):
            if match := SAME_AS.match(before):
                shown += 1
                assert text == (ROOT / match.group(1)).read_text(encoding="utf-8"), (
                    f"{document.name}:{line} differs from {match.group(1)}"
                )
    assert shown


def offline_argv(argv, demo):
    """``argv`` (after ``sq2img``) with the flags that keep generation small and on the demo model."""
    command = next((word for word in argv if not word.startswith("-")), None)
    extra = []
    if command in GENERATING and "--depth-only" not in argv:
        extra += TINY
        pairs = zip(argv[:-1], argv[1:], strict=True)
        units = {re.split("[=:]", value)[0] for option, value in pairs if option == "--condition"}
        for condition in units & set(EXTRA_CONDITIONS):
            extra += [f"--controlnet-{condition}", str(demo / "controlnet_seg")]
    if command == "decompose":
        extra += ["--threads", "1"]
    return [*argv, *extra, *single_file_checkpoints(argv, demo)]


def single_file_checkpoints(argv, demo):
    """Write the single-file checkpoint a command names by a relative ``--model`` path: the demo
    model in the original (LDM) layout community checkpoints ship in (:mod:`tests.ldm_format`);
    returns the flag that gives its configs offline (``--model-config``)."""
    from tests.ldm_format import save_ldm_checkpoint

    for option, value in zip(argv[:-1], argv[1:], strict=True):
        if option == "--model" and value.endswith(".safetensors") and not value.startswith(("/", "~")):
            if not Path(value).exists():
                save_ldm_checkpoint(demo / "model", Path(value))
            return ["--model-config", str(demo / "model")]
    return []


def expanded(argv):
    """``argv`` with each glob word replaced by its sorted matches, as the shell does (kept when none)."""
    out = []
    for word in argv:
        matches = sorted(glob.glob(word)) if any(c in word for c in "*?[") else []
        out += matches or [word]
    return out


def small_sweeps(folder, demo):
    """Make the copied sweeps draw small images with the demo model's ControlNets."""
    import tomllib

    from sq2img.batch import parse_conditions

    for sweep in folder.glob("examples/*.toml"):
        text = sweep.read_text(encoding="utf-8")
        sets = tomllib.loads(text).get("conditions", [{"depth": 1.0}])
        used = {name for units in (sets if isinstance(sets, list) else [sets]) for name in parse_conditions(units)}
        text = re.sub(r"(?m)^size\s*=.*$", 'size = "64x64"', text)
        text = re.sub(r"(?m)^steps\s*=.*$", "steps = 2", text)
        table = ", ".join(
            f'{condition} = "{demo / ("controlnet" if condition == "depth" else "controlnet_seg")}"'
            for condition in sorted(used)
        )
        sweep.write_text(text + f"controlnets = {{ {table} }}\n", encoding="utf-8")


@pytest.mark.parametrize("document", documents_with_commands(), ids=lambda document: document.name)
def test_shell_commands_run(document, tmp_path, monkeypatch, capsys, tiny_pipeline_dir, single_torch_thread):
    from sq2img.cli import main

    for name in ("examples", "prompts"):
        shutil.copytree(ROOT / name, tmp_path / name)
    small_sweeps(tmp_path, tiny_pipeline_dir)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SQ2IMG_MODEL", str(tiny_pipeline_dir / "model"))
    monkeypatch.setenv("SQ2IMG_CONTROLNET", str(tiny_pipeline_dir / "controlnet"))
    monkeypatch.setenv("SQ2IMG_THREADS", "1")
    monkeypatch.delenv("SQ2IMG_PROMPTS", raising=False)
    for line, argv in shell_commands(document):
        if skip_reason(argv):
            continue
        place = f"{document.relative_to(ROOT)}:{line}"
        assert argv[0] == "sq2img", f"{place}: `{shlex.join(argv)}` is no sq2img command; run it or add it to SKIPPED"
        status = main(offline_argv(expanded(argv[1:]), tiny_pipeline_dir))
        output = capsys.readouterr()
        expected = DOCUMENTED_STATUS.get(shlex.join(argv), 0)
        assert status == expected, (
            f"{place}: `{shlex.join(argv)}` exited {status}, not {expected}:\n{(output.out + output.err)[-2000:]}"
        )
