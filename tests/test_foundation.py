"""The install itself: import names, the doctor, the idempotent bootstrap."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(*cmd, cwd=ROOT):
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300)


def test_datasets_resolves_to_hugging_face_even_from_the_repository_root():
    out = run(sys.executable, "-c", "import datasets, stirfry_datasets; print(datasets.__file__); "
              "print(stirfry_datasets.__file__); import datasets.arrow_dataset")
    assert out.returncode == 0, out.stderr
    hf, ours = out.stdout.split()
    assert "site-packages" in hf and Path(ours).parent == ROOT / "datasets" / "stirfry_datasets"


def test_every_directory_has_a_distinct_import_name():
    out = run(sys.executable, "-c", "import stirfry_tasks, stirfry_datasets, stirfry_policy, stirfry_eval, lerobot_policy_stirfry")
    assert out.returncode == 0, out.stderr


def test_doctor_reports_a_vulkan_device_and_cuda_state():
    out = run(str(Path(sys.executable).parent / "stirfry"), "doctor")
    assert out.returncode == 0, out.stdout + out.stderr
    vulkan = next(line for line in out.stdout.splitlines() if line.startswith("Vulkan"))
    assert "llvmpipe" in vulkan or "GPU" in vulkan
    assert any(line.startswith("CUDA") for line in out.stdout.splitlines())
    assert "lerobot " in out.stdout and "mani-skill" in out.stdout


def test_bootstrap_is_idempotent():
    out = run("bash", "scripts/bootstrap.sh")
    assert out.returncode == 0, out.stderr
    assert "up to date" in out.stderr and "installing" not in out.stderr
    ready = out.stderr.strip().splitlines()[-1]  # the device of the one check process (doctor --check-install)
    assert ready.startswith("[bootstrap] ready; Vulkan device: ") and ("llvmpipe" in ready or "GPU" in ready)


def test_the_install_check_names_the_vulkan_device_and_the_video_decoder(capsys):
    from stirfry_tasks.doctor import main

    assert main(["doctor", "--check-install"]) == 0
    vulkan, video = capsys.readouterr().out.splitlines()
    assert vulkan.startswith("vulkan ") and ("llvmpipe" in vulkan or "GPU" in vulkan)
    assert video in ("video torchcodec", "video pyav (torchcodec cannot load: install ffmpeg shared libraries)")


def test_the_commit_stamp_names_the_commit_and_flags_uncommitted_code_but_not_rewritten_results_or_documents(tmp_path):
    import subprocess

    from stirfry_tasks.provenance import commit_stamp

    def git(*args):
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path, check=True,
                       capture_output=True)

    assert commit_stamp(tmp_path) == "unknown"
    git("init", "-q")
    (tmp_path / "code.py").write_text("x = 1\n")
    (tmp_path / "README.md").write_text("a guide\n")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "design.md").write_text("a decision\n")
    (tmp_path / "benchmarks" / "results").mkdir(parents=True)
    (tmp_path / "benchmarks" / "results" / "t.json").write_text("{}\n")
    git("add", "-A")
    git("commit", "-qm", "c")
    head = commit_stamp(tmp_path)
    assert len(head) >= 7 and "+" not in head
    (tmp_path / "benchmarks" / "results" / "t.json").unlink()  # a benchmark about to rewrite its table
    assert commit_stamp(tmp_path) == head
    (tmp_path / "README.md").write_text("a guide, edited beside a run\n")
    (tmp_path / "docs" / "design.md").write_text("a decision, edited\n")
    assert commit_stamp(tmp_path) == head
    (tmp_path / "code.py").write_text("x = 2\n")
    assert commit_stamp(tmp_path) == head + "+dirty"
