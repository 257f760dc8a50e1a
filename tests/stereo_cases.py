"""Small synthetic datasets for the stereo tests (rendered once per test session)."""

from fishnb.synth.dataset import SynthOptions, synthesize

SMALL_SIZE = (816, 683)  # a third of the paper's sensor, same field of view


def small_dataset(folder, scene: str, seed: int, pairs: int = 2):
    """Render a small dataset (few fish, small images) into ``folder`` and return it."""
    synthesize(folder, SynthOptions(scene=scene, pairs=pairs, seed=seed, fish=(8, 12), image_format="png"), size=SMALL_SIZE, overwrite=True, progress=False)
    return folder
