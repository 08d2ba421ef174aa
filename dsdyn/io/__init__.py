"""Reading and writing dsdyn artifacts: MCAP episodes, datasets, manifests, atomic files."""

from dsdyn.io.artifacts import OutputExists, atomic_path, prepare_output, sha256_file, write_json_atomic
from dsdyn.io.episodes import Episode, EpisodeError, EpisodeWriter, iter_episodes, read_episode, read_summary

__all__ = [
    "Episode",
    "EpisodeError",
    "EpisodeWriter",
    "OutputExists",
    "atomic_path",
    "iter_episodes",
    "prepare_output",
    "read_episode",
    "read_summary",
    "sha256_file",
    "write_json_atomic",
]
