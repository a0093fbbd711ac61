"""fashionnet's vocabularies and the paper's defaults, each defined here once.

Plain constants that import nothing, so every module, the command line and the config reader can
use them. The dataset label vocabularies (categories, landmark slots, the CTU mapping, the
in-lab columns, splits) live beside the readers in :mod:`fashionnet.data.labels`.
"""

from __future__ import annotations

#: Augmentation presets (SPEC §2.2): no augmentation, rotation, elastic warp, both.
PRESETS = ("none", "R", "EW", "R+EW")
#: Other spellings accepted for a preset name.
PRESET_ALIASES = {"R&EW": "R+EW", "R & EW": "R+EW"}
#: A preset as the paper's tables write it after the model's name ("Ours R & EW").
PRESET_LABELS = {"none": "", "R": "R", "EW": "EW", "R+EW": "R & EW"}

#: Model kinds: the paper's network (A-ORConv + S-ORAlign) and the Liu & Lu 2018 baseline.
MODEL_KINDS = ("paper", "baseline")
#: A model kind as the paper's tables name it.
MODEL_LABELS = {"paper": "Ours", "baseline": "Liu & Lu"}
#: Networks under FashionNet's branches: the paper's VGG-16 and the ImageNet-pretrained
#: EfficientNet-Lite0 (fashionnet.backbones).
BACKBONES = ("vgg16", "efficientnet-lite0")
#: model.backbone_weights value that starts the EfficientNet-Lite0 backbone untrained.
NO_WEIGHTS = "none"

#: The largest seed: numpy's global generator (seeded with every run's seed) takes 32 bits.
MAX_SEED = 2**32 - 1

#: Dataset reader formats (fashionnet.data.READERS).
DATA_FORMATS = ("deepfashion", "ctu", "inlab")
#: The data source that means "generated synthetic garments" (written in the DeepFashion
#: layout) instead of a dataset folder.
SYNTHETIC_SOURCE = "synthetic"
#: The styles one picture is drawn in (fashionnet.data.synthetic).
DRAWN_STYLES = ("upright", "robotic", "held")
#: The style of a dataset that mixes the drawn styles: picture i in DRAWN_STYLES[i % 3].
MIXED_STYLE = "mix"
#: A mix weighted towards the robot-lab scenes (issue 14): picture i in
#: MIX_CYCLES[MIXED_HELD_STYLE][i % 5], 3/5 held, 1/5 upright, 1/5 robotic. A cycle's length
#: must be coprime with the 8 categories (picture i has category i % 8), so that every
#: category is drawn in every style of the cycle.
MIXED_HELD_STYLE = "mix-held"
#: The drawn style of picture i of a mixed dataset: MIX_CYCLES[style][i % len(cycle)].
MIX_CYCLES = {
    MIXED_STYLE: DRAWN_STYLES,
    MIXED_HELD_STYLE: ("upright", "held", "robotic", "held", "held"),
}
#: Styles of a synthetic dataset (fashionnet.data.synthetic.generate, `fashionnet synth`).
SYNTHETIC_STYLES = (*DRAWN_STYLES, *MIX_CYCLES)

#: Where a run computes: CUDA when available, else the CPU; or forced.
DEVICES = ("auto", "cpu", "cuda")

#: Per-channel mean and standard deviation of ImageNet (RGB, images in [0, 1]), the input
#: normalisation of the network.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

#: Sigma in pixels of the network input of the Gaussian landmark targets (paper: 5 px at 224).
DEFAULT_HEATMAP_SIGMA = 5.0
#: Heatmap losses (config train.heatmap_loss): "mse" the paper's per-pixel squared error;
#: "bce" per-pixel binary cross-entropy against the Gaussian targets (its gradient on the
#: head's logits is p - t, where the MSE's is 2 (p - t) p (1 - p), which vanishes at the
#: maps' background level p ~ 0.005 that the branch starts at).
HEATMAP_LOSSES = ("mse", "bce")
#: The paper's network input size in pixels.
PAPER_INPUT_SIZE = 224
#: The paper's elastic warp at PAPER_INPUT_SIZE (Sec. III-B.2): alpha, sigma in pixels,
#: impulses n_S, and the probability that a training sample is warped.
PAPER_EW_ALPHA, PAPER_EW_SIGMA, PAPER_EW_POINTS, PAPER_EW_P = 500.0, 40.0, 3, 0.6
#: The paper's rotation (authors' code): angle ~ U(-180, 180) degrees with probability 0.9.
PAPER_ROTATION_DEGREES, PAPER_ROTATION_P = 180.0, 0.9
