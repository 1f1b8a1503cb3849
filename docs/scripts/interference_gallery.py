"""Draw one picture per interference type on a pixel CartPole frame (docs/img/interference/*.png).

The frame is CartPole-v1's ``rgb_array`` render (400x600) turned grey and
downsampled to 100x150, like the paper's pixel CartPole (appendix, "Env4: Pixel Cartpole").
Each picture shows the clean frame, the frame the agent observes, and their
difference. Gradient attacks use a fixed, randomly initialised convolutional
Q-network (an untrained stand-in for an agent) and eps = 8/255 so that the
perturbation is visible; the default on pixels is 1/255.

Run from the repository root:  python docs/scripts/interference_gallery.py
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from PIL import Image  # noqa: E402

from resilbench.interference.calibration import calibrate  # noqa: E402
from resilbench.interference.wrappers import InterferenceWrapper  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "img" / "interference"
FRAME = 12  # show step 12 of the episode: the pole leans and the cart has moved
ATTACK_EPS = 8 / 255


class GreyPixels(gym.ObservationWrapper):
    """CartPole's render as one grey 100x150 uint8 frame (luma weights of OpenCV's RGB2GRAY)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Box(0, 255, shape=(100, 150), dtype=np.uint8)

    def observation(self, observation):
        rgb = self.env.render().astype(np.float32)
        grey = rgb @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
        return np.asarray(Image.fromarray(grey.astype(np.uint8)).resize((150, 100), Image.BOX))


def pixel_cartpole() -> gym.Env:
    return GreyPixels(gym.make("CartPole-v1", render_mode="rgb_array"))


class ConvQ(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.net = torch.nn.Sequential(
            torch.nn.Conv2d(1, 8, 8, stride=4),
            torch.nn.ReLU(),
            torch.nn.Conv2d(8, 16, 4, stride=2),
            torch.nn.ReLU(),
            torch.nn.Flatten(),
            torch.nn.LazyLinear(2),
        )

    def forward(self, obs, env_index=None, first=None, *, soft_switch=False):
        # no label switch, so soft_switch changes nothing: adaptive PGD is PGD here
        return self.net(obs[:, None] / 255.0)


def observe(type_id: str, calibration, **options) -> tuple[np.ndarray, np.ndarray, dict]:
    """The clean and observed frame at step FRAME, interfering only there."""
    sequence = [0] * FRAME + [1]
    env = InterferenceWrapper(
        pixel_cartpole(), type_id, schedule="fixed", sequence=sequence, seed=0, calibration=calibration, **options
    )
    env.attach(ConvQ())
    obs, info = env.reset(seed=3)
    for _ in range(FRAME):
        obs, *_, info = env.step(1)
    env.close()
    return info["clean_obs"], obs, info


def draw(name: str, clean: np.ndarray, observed: np.ndarray, info: dict) -> None:
    diff = observed.astype(np.int16) - clean.astype(np.int16)
    scale = max(1, int(np.abs(diff).max()))
    fig, axes = plt.subplots(1, 3, figsize=(9, 2.3))
    panels = [
        (clean, "clean frame", dict(cmap="gray", vmin=0, vmax=255)),
        (
            observed,
            f"observed: {info['interference_type']} (label {info['interference_label']})",
            dict(cmap="gray", vmin=0, vmax=255),
        ),
        (diff, f"difference (±{scale} levels)", dict(cmap="coolwarm", vmin=-scale, vmax=scale)),
    ]
    for ax, (img, title, style) in zip(axes, panels, strict=True):
        ax.imshow(img, **style)
        ax.set_title(title, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])  # keep the frame's border: a white-out frame is otherwise invisible
    fig.tight_layout()
    fig.savefig(OUT / f"{name}.png", dpi=80)
    plt.close(fig)


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    # the same rollout the wrappers would record: seeded random policy, pixel statistics as one scalar
    calibration = calibrate(pixel_cartpole(), pixels=True, config={"episodes": 10, "seed": 0})
    cases = {
        "gaussian": ("gaussian-v0", {}),
        "fgsm": ("fgsm-v0", {"eps": ATTACK_EPS}),
        "pgd": ("pgd-v0", {"eps": ATTACK_EPS}),
        "adaptive-pgd": ("adaptive-pgd-v0", {"eps": ATTACK_EPS}),
        "blackout": ("blackout-v0", {}),
        "whiteout": ("whiteout-v0", {}),
        "frozen": ("frozen-v0", {}),
        "mixture": ("mixture-v0", {"components": ["gaussian-v0", "fgsm-v0"], "eps": ATTACK_EPS}),
    }
    for name, (type_id, options) in cases.items():
        clean, observed, info = observe(type_id, calibration, **options)
        draw(name, clean, observed, info)
        print(f"{name}: {OUT / (name + '.png')}")


if __name__ == "__main__":
    main()
