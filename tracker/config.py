"""``TrackerConfig``: the parameters of the filter and their validation.

The decisions behind the defaults (diffusion scale, pruning threshold, M3's switch test) are
in ``tracker.smc``'s module docstring.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from hulltrack.tracker.resampling import SCHEMES

__all__ = ["ACTION_LABELS", "DIFFUSION_SCALES", "DTYPES", "ESTIMATES", "ESTIMATE_GUARDS", "HEADINGS", "MODEL_MASSES", "PORTAL_RULES", "SPREAD_SAMPLES", "SWITCH_SCORES",
           "TrackerConfig"]

DIFFUSION_SCALES = ("step", "latent_spread", "dynamics_noise")
"""What one unit of Eq. 2's diffusion is in each model's latent space (``tracker.smc``)."""

PORTAL_RULES = ("likelihood", "variance")
"""How a portal move is decided (``TrackerConfig.portal_rule``)."""

SWITCH_SCORES = ("equal", "sum")
"""How M4 compares its current model with the models its portal hops reached."""

MODEL_MASSES = ("markov", "global")
"""How M5 shares its particles and its belief among the models (``TrackerConfig.model_mass``)."""

ACTION_LABELS = ("pose", "model")
"""How an independent bank's selected action is named (``TrackerConfig.action_label``)."""

HEADINGS = ("fixed", "track")
"""Whether the subject's heading is tracked (``TrackerConfig.heading``, ``tracker.heading``)."""

JUMP_MODELS = ("selected", "all")
"""Whose particles may take an evidence jump (``TrackerConfig.jump_models``)."""

MASS_EVIDENCE = ("unjumped", "all")
"""Which particles' likelihoods update M5's model masses (``TrackerConfig.mass_evidence``)."""

ESTIMATES = ("selected", "mixture")
"""Step 4's pose (``TrackerConfig.estimate``)."""

ESTIMATE_GUARDS = ("mode", "none")
"""What step 4 does when a model's weighted mean latent explains the frame worse than its
best particle (``TrackerConfig.estimate_guard``)."""

SPREAD_SAMPLES = ("real", "all")
"""The training latents a spread starts from (``TrackerConfig.spread_samples``)."""

DTYPES: dict[str, torch.dtype] = {"float32": torch.float32, "float64": torch.float64}
"""The predictors' dtypes on the hot path, by name."""


@dataclass(frozen=True)
class TrackerConfig:
    """Parameters of the filter (paper defaults where the paper gives one).

    Attributes
    ----------
    n_particles : total number of particles over all models (500 in Sec. 6).
    w_v, w_o : the weights of Eq. 1 (0.5, 0.5 in Sec. 6).
    sharpness : Eq. 1's log c is taken times ``sharpness`` (the effective weights are
        ``eq1_weights``: sharpness x (w_v, w_o)); 1 is the paper's literal exp(-0.5 sigma^2 -
        0.5 ||df||^2). How sharp Eq. 1 is depends on the feature units, which the paper leaves
        open (NOTES.md: "decide: feature normalization"); in this tool's normalized units
        (``descriptors.normalize``: median squared distance between nearest training frames
        1) 2 was chosen on training data (issue 11 §5). M5, 200 particles, RMS mm, mean of
        seeds 0-2 over four cross-subject clips of the leave-one-subject-out training
        subjects (07_06, 08_03 walk; 09_03, 09_04 run; 40 frames each) in a CMU 35 walk/jog
        bank / a real-transition window of 13_31 (toe touch -> twist -> jog, 98 frames) in a
        bank of 13_31's own labelled segments / the demo (seeds 0-4, 500 particles):
        sharpness 0.5: 89.2 / 186.6 / 21.4; 1: 73.0 / 190.1 / 13.7; 2: 69.6 / 190.2 / 13.5;
        3: 69.0 / 195.1 / 15.0; 4: 68.0 / 197.5 / 14.7; 8: 68.4 / 203.1 / 15.9. M3, M4
        and M1 gain on the cross-subject clips too (M3 75.3 -> 70.3 mm over the four),
        but on the demo (its banks of the final code, seeds 0-4, 1 -> 2) M5 goes 12.7 ->
        13.3 mm, M4 12.8 -> 27.0 mm and M1 43.6 ->
        50.7 mm: the demo's one synthetic body of the training's own kind is the case a
        sharper Eq. 1 helps least. ``--tracker sharpness=1`` is the paper's. A flatter
        Eq. 1 lets the weighted mean average over poses the frame has ruled out; a much
        sharper one leaves a few particles to carry a change of action. The feature
        optimum (``tracker.budget.feature_optimum``) of the four clips is 65.1, 69.6, 56.9 and
        74.3 mm against M5's 67.1, 76.6, 57.5 and 77.2 mm: at 2 the filter is within a few
        mm of what the features alone can tell.
    resampling : a name in ``tracker.resampling.SCHEMES``; "systematic" (default) |
        "stratified" | "multinomial" | "residual".
    diffusion : standard deviation of Eq. 2 in units of each model's diffusion scale.
    diffusion_scale : "step" | "latent_spread" | "dynamics_noise" (``tracker.smc``).
    spread_diffusion : diffusion around the training latents at a spread, same units.
    prune_ratio : step 5, particles with c < prune_ratio * max c are removed (0 disables).
    switch_ratio, switch_window : M3's switch test (``tracker.policies.SwitchTest``).
    portal_rule : how a particle at a portal decides to move (Sec. 4.3). "likelihood" (the
        default): with probability c_n / (c_m + c_n), Eq. 1 on the current frame at the
        portal's target in n and at the particle in m. "variance" (the paper's literal rule):
        exp(-s_n^2) / (exp(-s_m^2) + exp(-s_n^2)). The GP variance is ~0 at every training
        sample, so the paper's rule is ~1/2 at every portal whatever the frame shows; on the
        demo the likelihood rule lowers M5 from 21.0 to 17.2 mm (mean of seeds 0-2, issue 11).
    switch_score : how M4 (paths, switching) compares its selected model with the models its
        portal hops reached. "equal" (the default): each model's summed likelihood over its n
        best particles, n the smallest non-empty particle count, so that a handful of hopped
        particles are compared with as many of the current model's; "sum": step 4's summed
        likelihood, which the hopped few never win (on the demo M4 then never leaves walk:
        67 mm, against 13 mm with "equal").
    spread_samples : the training latents a spread (step 1, a re-spread, M3's switch test)
        starts from. "real" (the default): each model's own action frames; "all" (the
        paper's): real and synthesized samples. The synthesized samples of a model are poses
        of the paths to other actions, which fit those actions almost as well as their own
        models: spread there, M3 locks onto the wrong model (CMU 35 bank on subject 8's walk:
        106 mm with "all", 69 mm with "real").
    model_mass : how M5 holds its belief over the models (``tracker.policies.MarkovModelMass``).
        "global" (the paper's): one resampling over all particles of all models, so that a
        model's particle count is its share of the likelihood mass, and step 4 compares the
        models' summed likelihoods; a model that loses its particles can come back only
        through portal hops, and a few hopped particles decide the selection. "markov"
        (default): each model keeps its own mass, predicted by a Markov switching prior
        (leave the current action with probability ``switch_rate``) and updated by its
        particles' mean likelihood (each model's filter evidence); the particles are resampled
        within each model, every model keeps at least ``min_share`` of an even share, and
        step 4 selects the model of largest mass. Demo, seeds 0-4, M5 RMS: 18.3 mm ("global")
        -> 13.3 mm ("markov" with the defaults below); on a training subject's walk in a
        bank of another subject (CMU 08_08 in a CMU 35 bank, leave-one-subject-out data) M5
        stays at 65-66 mm either way (issue 11 §5, docs/results).
    switch_rate : "markov": the prior probability per frame of leaving the current action
        (spread evenly over the other models). It bounds every predicted mass below, so a
        switch needs about log((1 - rate) / rate) nats of evidence. First chosen on the demo
        (seeds 0-4, with ``estimate="mixture"``, M5 RMS): 0.02: 17.1 mm, 0.05: 16.0, 0.1:
        13.6, 0.2: 13.3, 0.3: 13.0 (a "rare switch" prior such as 0.02 makes the switch lag
        the transition by ~10 frames). 0.1 since the evidence jumps (``jump_share``): on the
        real-transition window of 13_31 (seeds 0-7, without jumps) 0.05 / 0.1 / 0.2 / 0.3
        name the right action away from transitions on 100 / 95 / 94 / 89 % of frames at
        191.2 / 191.6 / 189.5 / 191.7 mm, and with jumps 0.1 keeps it at 96 % (188.4 mm),
        where 0.2 falls to 85 %; the demo stays at 13.3 mm.
    min_share : "markov": each model keeps at least ceil(min_share * n_particles / M)
        particles after resampling (the rest follow the masses), so that a model can show
        that the subject changed action before portal hops bring particles to it.
    estimate : step 4's pose. "mixture" (default): the models' poses f_O^P (each of its
        weighted mean latent) averaged by the models' score shares, Bayesian model averaging,
        which equals "selected" away from transitions, where one model holds the mass;
        "selected" (the paper's): f_O^P of the weighted mean latent of the selected model.
        Demo, seeds 0-4 ("selected" -> "mixture"): M5 14.9 -> 13.3 mm, M4 12.9 -> 12.7 mm.
    action_label : how M3-M5 name the selected action. "pose" (default): the label of the
        selected model's training sample nearest to the estimate's latent, where a
        synthesized path sample shows the action of the path end it is nearer to (as M1 / M2
        name theirs); "model" (the paper's): the selected model's name, which calls a
        walk-like pose on a walk-to-jog path in the jog model "jog" (CMU 08_08 walk in a CMU
        35 bank: M5 selection away from transitions 92 % with "model", 97-100 % with "pose").
    heading : "fixed" (the paper's): the subject faces the training captures' way (a
        treadmill); "track": the heading is tracked through the volume descriptor's azimuth
        bins (``tracker.heading``), for a subject who faces any way, walks a curve or turns;
        needs volume features.
    heading_window : "track": the largest turn a frame, in azimuth divisions of 10 degrees:
        the particles' candidate headings either side of the predicted one.
    heading_jump : "track": the heading filter's probability a frame that the heading is
        anywhere (``tracker.heading``): how a front/back mirrored heading is left.
    estimate_guard : "mode" (default): when Eq. 1 on the frame is lower at a model's weighted
        mean latent than at its best particle, the model's estimate is the weighted mean of the
        particles within ``guard_radius`` of that best particle instead (one mean-shift step
        with a flat kernel, from the mode); "none": the paper's weighted mean latent always.
        A model's particle cloud can be split, along its cycle or between a path and its
        action: just after a change of action the model entered holds particles that its
        dynamics carried without the jumps' evidence (``jump_models``), and their mean falls
        between the parts, off the training latents, where f_O^P tends to the mean pose.
        Found on a training-only transition check (``tools/experiment/tuning.toml`` Set 12:
        CMU 35 walk <-> jog crossfades in a bank of subjects 7, 8 and 9): at the walk -> jog
        switch M5's jog-model mean lay 1.3-2.4 latent units from the nearest training latent
        and the estimate was 214-232 mm off for 3 frames, against 62-64 mm for its best
        particle. M5, 200 particles, seeds 0-2, RMS mm, "none" -> "mode" (radius 8): Set 12
        64.0 -> 59.4, Set 13 (the same crossfades, Set 2's CMU 35 bank) 21.1 -> 20.9, run
        09_05 75.8 -> 72.7; the four cross-subject clips, 13_31 (163.3 -> 164.6, seeds
        0-2) and the gait takes within 0.6 mm; the demo (seeds 0-4, 500 particles) 13.4 either
        way. Radius 6 / 8 / 12 over those twelve checks: mean 60.6 / 60.3 / 60.5 mm ("none"
        60.9). The baselines gain as well (Set 12, "none" -> "mode": M1 68.6 -> 64.7, M2 66.9
        -> 63.4, M3 67.5 -> 65.3, M4 72.7 -> 71.3; Set 13 M1 26.9 -> 21.3). Needs the frame's
        single feature: with ``heading="track"`` the paper's mean is kept.
    guard_radius : "mode": the radius about the best particle, in units of the model's
        diffusion (``diffusion`` x its diffusion scale; 8 at the defaults is 4 steps of the
        training motion).
    refine_steps : step 4's local refinement (``tracker.refine``): L-BFGS iterations that move
        each model's estimate to the MAP point of Eq. 1 times the particles' Gaussian (0: the
        paper's weighted mean latent, no refinement). The particles are not changed. Off by
        default: on the checks of ``sharpness`` (sharpness 2), 5 steps give 69.6 -> 67.2 mm
        on the four cross-subject clips and 190.2 -> 189.1 mm on 13_31, but 13.5 -> 14.9 mm
        on the demo, at about 5x the tracking time; the gain is the last few mm between the
        particles' mean and the feature optimum, which the demo's mismatched body turns into
        a loss.
    refine_prior : the refinement's Gaussian precision, in units of the particles' own
        spread (larger: stay nearer the weighted mean).
    jump_share : step 2's evidence jumps (``BankStateSpace.evidence_jumps``): the probability
        that a particle jumps, after its drift and diffusion, to a training latent of its own
        model drawn in proportion to Eq. 1 on the current frame (plus Eq. 2's diffusion), a
        data-driven proposal; 0 is the paper's (the dynamics alone). The error budget showed
        the filter losing within the right model (the oracle-selection track above the
        feature optimum) where the dynamics carry the particles off what the frame shows.
        Chosen on the checks of ``sharpness`` (M5, 200 particles, seeds 0-2; 13_31 seeds
        0-7; the demo seeds 0-4 at 500 particles), RMS mm and M5's selection away from
        transitions on 13_31: without jumps (switch rate 0.2): four cross-subject clips
        69.6, 13_31 189.5 (94 %), demo 13.5; 0.2 with ``jump_models="selected"``: 66.0,
        189.8 (85 %), 13.2; the same with ``switch_rate`` 0.1 (the defaults): 65.7, 188.4
        (96 %), 13.3. With "all", 0.1: 66.8, 193.2 (63 %): a model whose particles jump to
        its own best poses on every frame explains any frame, so every model's mass looks
        alike. M3 and M4 gain too (clips 70.3 -> 67.4 and 67.3 -> 65.3 mm; M4 on 13_31 326
        -> 273 mm). Not with ``heading="track"`` (``tracker.smc``): a jump to the best pose
        at a wrong heading explains that heading, and the heading filter never leaves it.
    jump_models : "selected" (step 4's last selected model: the other models keep the
        evidence of their dynamics) | "all".
    mass_evidence : "markov": which particles' likelihoods update a model's mass.
        "unjumped" (default): those that did not take an evidence jump on the frame, each
        model's mean over them (times its particle count, so that the sum over the model
        is the same estimate); "all": every particle's. A model's mass is updated by its
        filter's evidence, the frame's likelihood under the model's prediction, which the
        mean over particles drawn from the dynamics estimates; a jumped particle was drawn
        from the frame itself, so its likelihood counts the frame twice, and only in the
        selected model (``jump_models="selected"``): the model that holds the mass keeps it
        however badly its dynamics predicted the frame. The jumped particles still weigh in
        the model's pose and in its resampling. Chosen on the training-only tuning sets
        (``tools/experiment/tuning.toml``, volume, 200 particles, M5 RMS mm, "all" ->
        "unjumped"): the 13_31 window (seeds 0-7) 166.6 [162.4-174.8] -> 164.7 [162.2-165.5]
        mm, the right exercise named on 79 % of the frames away from transitions instead of
        74 %; Sets 8 and 10-14 (seeds 0-2) within 0.6 mm (mean +0.2); shape contexts on
        Sets 12-14 79.1 / 23.2 / 36.7 -> 78.2 / 23.4 / 37.6; the demo 13.5 -> 13.6 mm. With
        jumps in every model (``jump_models="all"``) it had named 13_31's exercises on 39 %.
    dtype : "float32" | "float64", the predictors' dtype on the hot path.
    device : torch device of the predictions.
    num_threads : torch threads during ``track`` (restored after); None leaves torch's
        setting. Default 1: the per-frame operations are small, and on the shared 2-core
        machine two threads oversubscribe the cores (bench/track.py, 6 x 500 particles:
        73 frames/s on one thread, 4-30 on two).
    """

    n_particles: int = 500
    w_v: float = 0.5
    w_o: float = 0.5
    sharpness: float = 2.0
    resampling: str = "systematic"
    diffusion: float = 0.5
    diffusion_scale: str = "step"
    spread_diffusion: float = 1.0
    prune_ratio: float = 1e-3
    switch_ratio: float = 1.5
    switch_window: int = 15
    portal_rule: str = "likelihood"
    switch_score: str = "equal"
    spread_samples: str = "real"
    model_mass: str = "markov"
    estimate: str = "mixture"
    action_label: str = "pose"
    heading: str = "fixed"
    heading_window: int = 2
    heading_jump: float = 1e-3
    switch_rate: float = 0.1
    min_share: float = 0.2
    estimate_guard: str = "mode"
    guard_radius: float = 8.0
    refine_steps: int = 0
    refine_prior: float = 1.0
    jump_share: float = 0.2
    jump_models: str = "selected"
    mass_evidence: str = "unjumped"
    dtype: str = "float32"
    device: str = "cpu"
    num_threads: int | None = 1

    def __post_init__(self) -> None:
        if self.n_particles < 1:
            raise ValueError(f"n_particles must be >= 1, got {self.n_particles}")
        if self.resampling not in SCHEMES:
            raise ValueError(f"unknown resampling {self.resampling!r}; one of {sorted(SCHEMES)}")
        if self.diffusion_scale not in DIFFUSION_SCALES:
            raise ValueError(f"unknown diffusion_scale {self.diffusion_scale!r}; one of "
                             f"{DIFFUSION_SCALES}")
        for name, allowed in (("portal_rule", PORTAL_RULES), ("switch_score", SWITCH_SCORES),
                              ("spread_samples", SPREAD_SAMPLES),
                              ("model_mass", MODEL_MASSES), ("estimate", ESTIMATES),
                              ("estimate_guard", ESTIMATE_GUARDS),
                              ("action_label", ACTION_LABELS), ("heading", HEADINGS),
                              ("jump_models", JUMP_MODELS),
                              ("mass_evidence", MASS_EVIDENCE)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"unknown {name} {getattr(self, name)!r}; one of {allowed}")
        if self.dtype not in DTYPES:
            raise ValueError(f"dtype must be one of {tuple(DTYPES)}, got {self.dtype!r}")
        for name in ("w_v", "w_o", "sharpness", "diffusion", "spread_diffusion", "prune_ratio",
                     "guard_radius"):
            if not (getattr(self, name) >= 0 and np.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)}")
        if not 0 < self.switch_rate < 0.5:
            raise ValueError(f"switch_rate must be in (0, 0.5), got {self.switch_rate}")
        if not 0 <= self.min_share <= 1:
            raise ValueError(f"min_share must be in [0, 1], got {self.min_share}")
        if self.prune_ratio >= 1:
            raise ValueError(f"prune_ratio must be < 1, got {self.prune_ratio}")
        if self.refine_steps < 0 or not (self.refine_prior > 0 and np.isfinite(self.refine_prior)):
            raise ValueError(f"refine_steps must be >= 0 and refine_prior finite and > 0, got "
                             f"{self.refine_steps}, {self.refine_prior}")
        if not (0 <= self.jump_share <= 1):
            raise ValueError(f"jump_share must be in [0, 1], got {self.jump_share}")
        if self.num_threads is not None and self.num_threads < 1:
            raise ValueError(f"num_threads must be >= 1 or None, got {self.num_threads}")
        if not self.switch_ratio > 1 or self.switch_window < 3:
            raise ValueError("switch_ratio must be > 1 and switch_window >= 3")

    @property
    def eq1_weights(self) -> tuple[float, float]:
        """(w_v, w_o) as Eq. 1 uses them: the paper's weights times ``sharpness``."""
        return self.sharpness * self.w_v, self.sharpness * self.w_o

    @property
    def torch_dtype(self) -> torch.dtype:
        """``dtype`` as a torch dtype."""
        return DTYPES[self.dtype]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrackerConfig:
        """The config of ``to_dict`` (e.g. ``TrackResult.config``); unknown keys are an error."""
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown TrackerConfig keys {sorted(unknown)}")
        return cls(**d)
