"""`solve --max-memory` (issue 16): a method that would need more is refused with one line naming the
method, its estimate and the limit, and nothing is saved; a bad size is named."""
from triplet_at.app.cli.main import main
from triplet_at.core.project_file import file_fingerprint, load_project, save_project
from triplet_at.core.synthetic_block import make_block


def test_max_memory_refuses_and_saves_nothing(tmp_path, capsys):
    block, _ = make_block(2, 8, seed=3)
    path = tmp_path / "b.tat"
    save_project(block.project, path)
    before = file_fingerprint(path)
    assert main(["solve", str(path), "--method", "bundle", "--max-memory", "1M", "--save"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("triplet-at: error: bundle needs about ") and "--max-memory 1 MB; not started" in err
    assert len(err.splitlines()) == 1 and file_fingerprint(path) == before and not load_project(path).results
    assert main(["solve", str(path), "--method", "bundle", "--max-memory", "lots"]) == 1
    assert "--max-memory: 'lots' is not a size" in capsys.readouterr().err
    assert main(["solve", str(path), "--method", "triplets", "--max-memory", "8G", "--save"]) == 0
    assert "triplets" in load_project(path).results
