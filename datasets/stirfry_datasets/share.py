"""Sharing a stirfry dataset on the Hugging Face Hub, through LeRobot's own `LeRobotDataset.push_to_hub`.

LeRobot uploads the folder and then writes its own dataset card (README.md) from a template; `hub_card`
fills that template with this dataset's description (the card `stirfry-data` wrote: how it was made, the
episode table), the paper, the licence and the tags, so the card on the Hub keeps what the local one says.
"""

from __future__ import annotations

from pathlib import Path

from .record import read_splits, require_dataset

TAGS = ["robotics", "stir-fry", "bimanual", "non-prehensile", "maniskill", "franka-panda", "simulation"]
LICENSE = "apache-2.0"
PAPER = "https://doi.org/10.1109/LRA.2022.3153728"
CITATION = """@article{liu2022stirfry,
  title   = {Robot Cooking with Stir-fry: Bimanual Non-prehensile Manipulation of Semi-fluid Objects},
  author  = {Liu, Junjia and Chen, Yiting and Dong, Zhipeng and Wang, Shixiong and Calinon, Sylvain and Li, Miao
             and Chen, Fei},
  journal = {IEEE Robotics and Automation Letters},
  year    = {2022}
}"""


def _description(root: Path) -> str:
    """The body of the card stirfry-data wrote (its front matter dropped: the Hub card has its own)."""
    text = (root / "README.md").read_text() if (root / "README.md").exists() else ""
    if text.startswith("---"):
        text = text.split("---", 2)[-1]
    return text.strip()


def load_for_push(root: Path, repo_id: str):
    """The dataset at `root` as LeRobot loads it, which checks the folder locally; a clear error otherwise."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if repo_id.count("/") != 1 or not all(repo_id.split("/")):
        raise ValueError(f"--repo-id {repo_id!r}: use USER/NAME (or ORG/NAME) on the Hugging Face Hub")
    root = require_dataset(root)
    read_splits(root)  # a stirfry dataset, with its splits
    try:
        return LeRobotDataset(repo_id, root=root)
    except Exception as exc:  # LeRobot's own checks of the files (a partly deleted folder, a wrong version)
        raise ValueError(f"{root}: LeRobot cannot load this dataset ({type(exc).__name__}: {exc})") from None


def card_fields(dataset) -> dict:
    """What LeRobot's card template is filled with, beyond the dataset's info."""
    return dict(license=LICENSE, dataset_description=_description(Path(dataset.root)), paper=PAPER,
                citation_bibtex=CITATION)


def hub_card(dataset):
    """The dataset card LeRobot pushes (`push_to_hub` builds the same from the same fields)."""
    from lerobot.datasets.utils import create_lerobot_dataset_card

    return create_lerobot_dataset_card(tags=TAGS, dataset_info=dataset.meta.info, repo_id=dataset.repo_id,
                                       **card_fields(dataset))


def push(root: Path, repo_id: str, private: bool = False, branch: str | None = None) -> str:
    """Upload `root` (data, videos, metadata) to `repo_id` and write its card; -> the dataset's URL."""
    dataset = load_for_push(root, repo_id)
    hub_card(dataset)  # built before anything is uploaded: a card that cannot be made fails here, offline
    try:
        dataset.push_to_hub(branch=branch, tags=TAGS, private=private, **card_fields(dataset))
    except Exception as exc:  # huggingface_hub raises several types for no token, no network, no permission
        raise ConnectionError(f"could not push {root} to the Hub as {repo_id} ({type(exc).__name__}: {exc}). Log in "
                              "with `hf auth login` (or set HF_TOKEN to a token with write access) and check the "
                              "network; nothing is changed locally") from None
    return f"https://huggingface.co/datasets/{repo_id}"
