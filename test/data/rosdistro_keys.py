"""Regenerate test/data/rosdistro_keys.txt from a ros/rosdistro checkout (not run by the tests,
which must not need the network):

    git clone https://github.com/ros/rosdistro /tmp/rosdistro
    python3 test/data/rosdistro_keys.py /tmp/rosdistro > test/data/rosdistro_keys.txt

[rosdep]: the top-level keys of rosdep/base.yaml and rosdep/python.yaml (system and pip
dependencies); [ros]: the package names released in every distribution the package supports.
"""
import pathlib
import subprocess
import sys

import yaml

DISTROS = ("jazzy", "kilted")


def released_packages(path: pathlib.Path) -> set[str]:
    repos = yaml.safe_load(path.read_text())["repositories"]
    out = set()
    for name, repo in repos.items():
        release = repo.get("release")
        if release:
            out.update(release.get("packages", [name]))
    return out


def main(root: str) -> None:
    root = pathlib.Path(root)
    commit = subprocess.run(["git", "-C", str(root), "log", "-1", "--format=%H %cs"],
                            capture_output=True, text=True).stdout.strip() or "unknown commit"
    rosdep = set()
    for name in ("base.yaml", "python.yaml"):
        rosdep.update(yaml.safe_load((root / "rosdep" / name).read_text()))
    ros = set.intersection(*(released_packages(root / d / "distribution.yaml") for d in DISTROS))
    print(f"# Key names of ros/rosdistro at {commit} (https://github.com/ros/rosdistro),")
    print("# made by test/data/rosdistro_keys.py: [rosdep] = the top-level keys of rosdep/base.yaml and")
    print(f"# rosdep/python.yaml; [ros] = the packages released in all of {', '.join(DISTROS)}.")
    print("[rosdep]")
    print("\n".join(sorted(rosdep)))
    print("[ros]")
    print("\n".join(sorted(ros)))


if __name__ == "__main__":
    main(sys.argv[1])
