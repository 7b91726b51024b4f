"""The shipped simulate recipe (params/sim_dataset.yaml) parses into valid argvs, and --datasets selects from it."""

from __future__ import annotations

from pathlib import Path

import pytest

from e2depth_ros.errors import E2DepthError
from e2depth_ros.sim.cli import build_parser, main, recipe_argvs, select_datasets

RECIPE = Path(__file__).resolve().parents[2] / "params" / "sim_dataset.yaml"


def test_shipped_recipe_gives_one_valid_argv_per_dataset(tmp_path: Path) -> None:
    argvs = recipe_argvs(RECIPE, tmp_path, ["--quiet"])
    assert {"davis346", "half", "davis346_b", "test346_day"} <= set(argvs)
    seeds = set()
    for name, argv in argvs.items():
        args = build_parser().parse_args(argv)
        assert args.out == tmp_path / name and args.quiet
        seeds.add((args.seed, args.first_index))
    # datasets sharing a seed would share scenes; the only reuse is the deliberate re-render at another index
    assert len(seeds) == len(argvs)


def test_datasets_selects_in_recipe_order_and_rejects_unknown_names(tmp_path: Path) -> None:
    argvs = recipe_argvs(RECIPE, tmp_path, [])
    assert list(select_datasets(argvs, ["test346_day", "davis346_b"])) == ["davis346_b", "test346_day"]
    assert select_datasets(argvs, None) == argvs
    with pytest.raises(E2DepthError, match="nope not in the recipe"):
        select_datasets(argvs, ["davis346", "nope"])


def test_datasets_needs_a_recipe(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--out", str(tmp_path / "x"), "--datasets", "davis346"]) == 1
    assert "--datasets selects entries of a --config recipe" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_unknown_recipe_option_is_an_error(tmp_path: Path) -> None:
    bad = tmp_path / "r.yaml"
    bad.write_text("datasets:\n  a:\n    sequences: 1\n    colour: red\n")
    with pytest.raises(E2DepthError, match="unknown option 'colour'"):
        recipe_argvs(bad, tmp_path, [])


@pytest.mark.parametrize("quiet", [False, True])
def test_recipe_names_each_dataset_on_the_progress_stream_not_as_a_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], quiet: bool
) -> None:
    recipe = tmp_path / "r.yaml"
    recipe.write_text("datasets:\n  tiny:\n    fixture: true\n    sequences: 1\n    seconds: 0.2\n    workers: 1\n")
    out = tmp_path / "data"
    assert main(["--config", str(recipe), "--out", str(out), *(["--quiet"] if quiet else [])]) == 0
    assert (out / "tiny" / "dataset.json").is_file()
    err = capsys.readouterr().err
    assert "WARNING" not in err
    assert ("dataset tiny (1/1)" in err) is not quiet
