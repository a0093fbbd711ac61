"""``fashionnet experiment ablation``: the paper's ablation ({baseline, paper} x {none, R, EW,
R+EW} x seeds) at a size that runs on a CPU.

Every cell trains on synthetic "upright" garments (catalogue-like; validation on upright too)
and is tested on synthetic "robotic" garments (any orientation, crumpled, clutter, robot-arm
occluders; drawn with a different seed, so no garment is shared with training), on synthetic
"held" robot-lab scenes (garments draped by the cloth model and held by two robot arms,
cropped to their bbox) and on an in-lab-format folder (the paper's robot images). This
mirrors the paper's "trained on DeepFashion, tested on CTU / in-lab" tables. Beside the
cells, every table has a "Mean layout (train)" row (``fashionnet.baselines``: every landmark
at its mean bbox-relative position over the training split); a cell is only worth reading
where it beats it.

Modules: ``grid`` (cells and their table order), ``settings`` (grid sizes, read from
``fashionnet/configs/ablation.toml``), ``testsets`` (robotic, held and in-lab test sets, scoring),
``cells`` (training and scoring one cell, in this or worker processes), ``summary`` (mean /
std over seeds), ``report`` (the paper's tables, bar chart), ``ablation`` (the whole run:
:func:`fashionnet.experiment.ablation.run_ablation`), ``commands`` (the CLI subcommand).

Output folder DIR:

    settings.json            sizes of the grid (a rerun with other sizes is refused)
    runs/<model>-<aug>-s<seed>/   one training run each (fashionnet.rundir layout) + cell.json
    logs/<cell>.log          the training epoch lines of each cell
    ablation.json            every cell's metrics (upright test, robotic, held, in-lab), the
                             per-setting mean / std over seeds, settings, machine, timing
    ablation.md              the paper's tables (per-landmark NE + Avg.; per-class top-1/top-3)
    ablation.png             mean NE and top-1 per setting, error bars = std over seeds
    overlays/*.png           predictions of the first seed of each setting (paper Fig. 1 style)

A finished cell (its cell.json) is skipped on rerun; an interrupted one resumes from its
``last.pt``. Scores follow SPEC §2.4: NE in coordinates normalised by the network input;
top-k with cross-dataset masking (robotic: the synthetic classes; in-lab: the paper's six
in-lab classes plus any other class present in the folder). Evaluation images are cropped to
their bbox and resized, as in training.

Each cell is a plain ``fashionnet.train`` run: the elastic warp keeps the paper's displacement
relative to the image at the small input (``fashionnet.inputs.warp_parameters``), and the
landmark branch starts at the targets' background level
(``LandmarkBranch.init_for_targets``).
"""
