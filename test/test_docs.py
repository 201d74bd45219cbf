"""The user documentation against the code: README.md's size, links and generated tables, and the
figures of docs/measurements.md (bench/measurements.py) that the README quotes."""
import importlib.util
import pathlib
import re
import shutil
import subprocess

import pytest

from lpv_mpc_av.tools import doc_blocks, readme_tables

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
MEASUREMENTS = ROOT / "docs" / "measurements.md"
MAX_README_LINES = 250
FORBIDDEN = "SPEC" + ".md"  # spelled apart so that this file does not match itself
PACKAGE_DIRS = ("av_foundation", "av_plant_sim", "reference_publisher", "lpv_mpc_controller", "lpv_mpc_av",
                "bench", "test", "config", "launch", "scripts", "interfaces", "docs")


def _bench_measurements():
    spec = importlib.util.spec_from_file_location("bench_measurements", ROOT / "bench" / "measurements.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _rows(block: str) -> list[list[str]]:
    """The data rows of the markdown table(s) in ``block``, as lists of stripped cells."""
    rows = []
    for line in block.splitlines():
        if line.startswith("|") and not re.match(r"^\|[-:| ]+\|$", line):
            rows.append([c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]])
    return [r for r in rows if r and r[0] != "scenario"]


def _tracked_files() -> list[pathlib.Path]:
    git = shutil.which("git")
    if git is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    out = subprocess.run([git, "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60).stdout
    return [ROOT / p for p in out.decode().split("\0") if p]


def test_readme_is_at_most_250_lines():
    n = len(README.read_text().splitlines())
    assert n <= MAX_README_LINES, f"README.md has {n} lines (at most {MAX_README_LINES}: details go to docs/)"


def test_readme_keeps_the_two_commands_on_its_first_screen():
    first = README.read_text().splitlines()[:25]
    assert any(line.startswith("make demo") for line in first)
    assert any(line.startswith("make test") for line in first)
    assert "no ROS install" in " ".join(first)


def test_no_tracked_file_mentions_the_internal_spec():
    hits = []
    for path in _tracked_files():
        if not path.is_file():
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue
        hits += [f"{path.relative_to(ROOT)}:{i}" for i, line in enumerate(text.splitlines(), 1) if FORBIDDEN in line]
    assert not hits, f"{FORBIDDEN} is not shipped to users; refer to docs/model.md instead: {hits}"


def _links(md: pathlib.Path) -> list[tuple[str, str]]:
    """(target file, anchor) of every relative markdown link in ``md``."""
    out = []
    for target in re.findall(r"\]\(([^)\s]+)\)", md.read_text()):
        if re.match(r"^[a-z]+:", target) or target.startswith("#"):
            continue
        path, _, anchor = target.partition("#")
        out.append((path, anchor))
    return out


def _anchors(md: pathlib.Path) -> set[str]:
    heads = re.findall(r"^#+ (.+)$", md.read_text(), flags=re.M)
    return {re.sub(r"[^\w\- ]", "", h).strip().lower().replace(" ", "-") for h in heads}


@pytest.mark.parametrize("md", [README] + sorted((ROOT / "docs").glob("*.md")), ids=lambda p: p.name)
def test_every_relative_link_exists(md):
    bad = []
    for path, anchor in _links(md):
        target = (md.parent / path).resolve()
        if not target.exists():
            bad.append(path)
        elif anchor and target.suffix == ".md" and anchor not in _anchors(target):
            bad.append(f"{path}#{anchor}")
    assert not bad, f"{md.name} links to what does not exist: {bad}"


def test_readme_links_into_docs():
    targets = {p for p, _ in _links(README) if p.startswith("docs/")}
    assert {"docs/architecture.md", "docs/model.md", "docs/measurements.md", "docs/parameters.md"} <= targets


@pytest.mark.parametrize("md", [README] + sorted((ROOT / "docs").glob("*.md")), ids=lambda p: p.name)
def test_every_file_path_named_in_the_docs_exists(md):
    """A module, config or test path in backquotes must exist (catches paths that moved)."""
    dirs = "|".join(PACKAGE_DIRS)
    names = re.findall(rf"`((?:{dirs})/[\w/.-]*\w)(?:[` :(])", md.read_text())
    placeholder = re.compile(r"(^|[/._-])[A-Z][A-Z_]*([/._-]|$)")  # config/plants/MODEL.yaml, DIR/...
    missing = sorted({n for n in names if not placeholder.search(n) and not (ROOT / n).exists()})
    assert not missing, f"{md.name} names paths that do not exist: {missing}"


def test_generated_tables_equal_the_code():
    stale = readme_tables.stale()
    assert not stale, f"regenerate with `python -m lpv_mpc_av.tools.readme_tables`: {stale}"


def test_parameter_tables_list_every_declared_parameter():
    text = (ROOT / "docs" / "parameters.md").read_text()
    for node, specs in readme_tables.node_parameters().items():
        for s in specs:
            assert f"| `{s.name}` |" in text, f"{node}: {s.name} missing from docs/parameters.md"


def test_readme_headline_quotes_docs_measurements():
    readme = _rows(doc_blocks.read_block(README.read_text(), "headline"))
    text = MEASUREMENTS.read_text()
    headline = _rows(doc_blocks.read_block(text, "measurements:headline"))
    assert len(readme) >= 8 and readme == headline
    full = {(r[0], r[1]): r for name in ("measurements:thesis", "measurements:default")
            for r in _rows(doc_blocks.read_block(text, name))}
    for scenario, controller, rms, mx, outcome in readme:
        r = full[(scenario, controller)]
        assert (r[2], r[3], r[5]) == (rms, mx, outcome), (scenario, controller)


def test_every_measurements_block_names_its_command():
    text = MEASUREMENTS.read_text()
    names = doc_blocks.block_names(text)
    assert {"measurements:headline", "measurements:thesis", "measurements:default", "measurements:pso",
            "robustness", "step_latency", "closed_loop", "horizon_study"} <= set(names)
    for name in names:
        first = doc_blocks.read_block(text, name).strip().splitlines()[0]
        assert re.search(r"`python bench/\w+\.py[^`]*`", first), f"block {name} does not start with its command"


def test_headline_figures_are_what_the_code_gives_now():
    """Run each headline row's own command (from docs/measurements.md) and compare the figures."""
    bench = _bench_measurements()
    text = MEASUREMENTS.read_text()
    rows = {(r[0], r[1]): r for name in ("measurements:thesis", "measurements:default")
            for r in _rows(doc_blocks.read_block(text, name))}
    for scenario, controller, rms, mx, outcome in _rows(doc_blocks.read_block(text, "measurements:headline")):
        cmd = rows[(scenario, controller)][6].strip("`")
        assert cmd.startswith("lpv-mpc sim ") and cmd.endswith(" --out DIR")
        m = bench.run(cmd.split()[1:-2])
        assert (f"{m['cross_track_rms_m']:.4f}", f"{m['cross_track_max_m']:.4f}", bench.outcome(m)) == \
            (rms, mx, outcome), cmd


def test_quick_measurements_write_every_block_with_its_command(tmp_path, monkeypatch):
    bench = _bench_measurements()
    monkeypatch.setattr(bench, "CONTROLLERS", ("lpv", "lti"))  # the headline's two: fewer runs, same blocks
    monkeypatch.setattr(bench, "PSO_CONTROLLERS", ("lpv",))
    runs = []
    real = bench.run
    monkeypatch.setattr(bench, "run", lambda argv: runs.append(argv) or real(argv))
    out = tmp_path / "m.md"
    out.write_text(MEASUREMENTS.read_text())
    readme_before = README.read_text()
    assert bench.main(["--quick", "--out", str(out)]) == 0
    text = out.read_text()
    assert README.read_text() == readme_before
    for name in ("measurements:thesis", "measurements:default", "measurements:pso"):
        rows = _rows(doc_blocks.read_block(text, name))
        assert rows and all("--duration 5 " in r[-1] for r in rows), name
    assert len(runs) == len({tuple(a) for a in runs}) and all("--duration" in a for a in runs)


def test_doc_blocks_refuse_missing_or_repeated_markers():
    b, e = doc_blocks.markers("x")
    assert doc_blocks.replace_block(f"a\n{b}\nold\n{e}\nz", "x", "new") == f"a\n{b}\nnew\n{e}\nz"
    for bad in ("no markers", f"{b}\n{b}\n{e}", f"{e}\n{b}"):
        with pytest.raises(doc_blocks.BlockError):
            doc_blocks.replace_block(bad, "x", "new")


def test_bench_command_drops_only_where_output_goes():
    argv = ["--rate", "160", "--domain", "160", "--measurements", "--out=x", "--sigkill", "5"]
    got = doc_blocks.bench_command("bench/recorder.py", argv, drop_with_value=("--domain", "--out"))
    assert got == "python bench/recorder.py --rate 160 --sigkill 5"


def test_recorded_puts_what_was_printed_after_its_command(tmp_path, capsys):
    b, e = doc_blocks.markers("demo")
    doc = tmp_path / "m.md"
    doc.write_text(f"# m\n{b}\nold\n{e}\n")
    with doc_blocks.recorded("demo", "python bench/x.py --n 1", path=doc):
        print("| a | b |")
    body = doc_blocks.read_block(doc.read_text(), "demo")
    assert body.startswith("`python bench/x.py --n 1` (") and body.endswith("):\n\n| a | b |")
    assert "| a | b |" in capsys.readouterr().out
    with doc_blocks.recorded("demo", "python bench/x.py", enabled=False, path=doc):
        print("other")
    assert "other" not in doc.read_text()
