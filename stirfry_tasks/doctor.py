"""`stirfry doctor`: what this install runs on. The first thing to run when something does not work."""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata as md
import platform
import sys

PACKAGES = ["lerobot", "mani-skill", "sapien", "torch", "gymnasium", "numpy", "opencv-python-headless",
            "opencv-python", "torchcodec", "av", "lerobot_policy_stirfry"]


def version(dist: str) -> str:
    try:
        return md.version(dist)
    except md.PackageNotFoundError:
        return "not installed"


def vulkan_device() -> tuple[bool, str]:
    """(usable, description) of the Vulkan device SAPIEN renders with (needed even for state-only physics)."""
    try:
        import sapien

        sapien.Device("cuda" if cuda_present() else "cpu")
        summary = sapien.render.get_device_summary().strip()
        return True, summary.splitlines()[0] if summary else "unknown device"
    except Exception as exc:  # SAPIEN raises RuntimeError for a missing/rejected driver
        return False, (f"{type(exc).__name__}: {exc}. Install Mesa >= 25 lavapipe (Debian bookworm: "
                       "apt-get install -t bookworm-backports mesa-vulkan-drivers libvulkan1) or a GPU Vulkan "
                       "driver; scripts/bootstrap.sh does this on Debian bookworm as root.")


def cuda_present() -> bool:
    import torch

    return torch.cuda.is_available()


def video_decoder() -> str:
    try:
        importlib.import_module("torchcodec.decoders")
        return "torchcodec"
    except Exception:
        return "pyav (torchcodec cannot load: install ffmpeg shared libraries)"


def registered() -> str:
    """Whether stock LeRobot discovery finds our policy and env, exactly as lerobot-train / lerobot-eval do."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs.configs import EnvConfig
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    policy = "structured_transformer" in PreTrainedConfig.get_known_choices()
    env = "stirfry" in EnvConfig.get_known_choices()
    return f"policy structured_transformer: {'yes' if policy else 'NO'}, env stirfry: {'yes' if env else 'NO'}"


def report() -> int:
    print(f"python      {sys.version.split()[0]} ({sys.executable})")
    print(f"platform    {platform.platform()}")
    for dist in PACKAGES:
        print(f"{dist:<24}{version(dist)}")
    import cv2

    print(f"cv2         {cv2.__version__} from {cv2.__file__}")
    print(f"CUDA        {'yes: ' + __import__('torch').cuda.get_device_name(0) if cuda_present() else 'no (CPU only)'}")
    ok, device = vulkan_device()
    print(f"Vulkan      {device}")
    print(f"video       {video_decoder()}")
    try:
        print(f"LeRobot     {registered()}")
    except Exception as exc:
        print(f"LeRobot     discovery failed: {type(exc).__name__}: {exc}")
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="stirfry", description="stirfry utilities")
    sub = parser.add_subparsers(dest="command", required=True)
    doctor = sub.add_parser("doctor", help="print versions, the Vulkan device SAPIEN sees and CUDA presence")
    doctor.add_argument("--check-vulkan", action="store_true", help="only check Vulkan; exit 1 if unusable")
    doctor.add_argument("--check-install", action="store_true",
                        help="what scripts/bootstrap.sh checks, in one process: a 'vulkan DEVICE' line and a "
                             "'video DECODER' line; exit 1 if Vulkan is unusable")
    args = parser.parse_args(argv)
    if args.check_vulkan or args.check_install:
        ok, device = vulkan_device()
        print(f"vulkan {device}" if args.check_install else device)
        if args.check_install:
            print(f"video {video_decoder()}")
        return 0 if ok else 1
    return report()


if __name__ == "__main__":
    sys.exit(main(["doctor", *sys.argv[1:]]))
