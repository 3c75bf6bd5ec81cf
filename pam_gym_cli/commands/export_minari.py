"""pam-gym export-minari: recordings (simulated or measured on a bench) as a Minari dataset for offline RL."""

from __future__ import annotations

import argparse
import sys

from pam_gym_cli.options import existing_file


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("export-minari", help="write recordings (simulated or bench) as a Minari dataset for "
                                                  "offline RL (needs the extra [minari])")
    parser.add_argument("recordings", nargs="+", type=existing_file, metavar="RECORDING",
                        help="recording files (.npz), e.g. from pam-gym record or a bench env's recording_dir; "
                             "one episode per member")
    parser.add_argument("--dataset-id", required=True,
                        help="Minari's [namespace/]name-v<version>, e.g. pam/bench-pid-v0; written under "
                             "MINARI_DATASETS_PATH (default ~/.minari/datasets)")
    parser.add_argument("--description", default=None,
                        help="the dataset's description (default: its layout, units and reward)")
    parser.add_argument("--algorithm-name", default=None, help="the policy that made the recordings")
    parser.add_argument("--author", default=None, help="the dataset's author")
    parser.add_argument("--author-email", default=None, help="the author's e-mail address")
    parser.add_argument("--code-permalink", default=None, help="a link to the code that made the recordings")
    return parser


def run(args: argparse.Namespace) -> int:
    from pam_gym.recording_minari import export_minari

    try:
        dataset = export_minari(args.recordings, args.dataset_id, description=args.description,
                                algorithm_name=args.algorithm_name, author=args.author,
                                author_email=args.author_email, code_permalink=args.code_permalink)
    except (ValueError, ModuleNotFoundError) as exc:  # RecordingError is a ValueError
        print(f"pam-gym export-minari: error: {exc}", file=sys.stderr)
        return 2
    print(f"{dataset.id}: {dataset.total_episodes} episode(s), {dataset.total_steps} steps in "
          f"{dataset.storage.data_path.parent}")
    return 0
