"""Drawing of the muscle, the mass and the reference with pygame (as Gymnasium's classic-control envs)."""

from __future__ import annotations

import math

import numpy as np

from pam_gym.extras import require
from pam_gym.physics import formulas
from pam_gym.physics.params import PAMParams

_WIDTH, _HEIGHT = 360, 540

#: [frames per simulated second] how often a picture is drawn: smooth to the eye, and at a 1 kHz control
#: rate a drawing every 20th step.
DRAW_RATE = 50.0


def steps_per_frame(dt: float) -> int:
    """Control periods between two drawn pictures: about ``1 / (DRAW_RATE dt)``, at least 1 (``dt`` in s)."""
    return max(1, round(1.0 / (DRAW_RATE * dt)))


def video_fps(dt: float) -> float:
    """``metadata["render_fps"]``: one frame per control period ``dt`` [s], as Gymnasium's ``RecordVideo``
    and SB3's ``VecVideoRecorder`` capture them (a frame after every step), so that a video plays at
    simulated speed (an int where ``1 / dt`` is one)."""
    fps = 1.0 / dt
    return round(fps) if math.isclose(fps, round(fps), rel_tol=1e-9) else fps


class MuscleRenderer:
    """Draws one plant: the braided muscle (its diameter from the braid geometry,
    D = sqrt(b^2 - L^2) / (n pi)), the hanging mass, the reference (red line
    where the top of the mass should be), a pressure bar and a valve bar."""

    def __init__(self, params: PAMParams, human: bool = False, fps: int = 50) -> None:
        pygame = require("pygame", "rendering")
        self.pygame = pygame
        self.params = params
        self.human = human
        self.fps = fps
        if human:  # only the display: pygame.init() would also open the sound card
            pygame.display.init()
            self.screen = pygame.display.set_mode((_WIDTH, _HEIGHT))
            pygame.display.set_caption("PAMPosition-v0")
            self.clock = pygame.time.Clock()
        else:
            self.screen = pygame.Surface((_WIDTH, _HEIGHT))
        # metres to pixels: the longest muscle plus the mass fills about 70 % of the height
        self.scale = 0.7 * _HEIGHT / (params.rest_length + 0.08)

    def _muscle_diameter(self, length: float) -> float:
        return formulas.diameter(length, self.params.braid_constants[0], self.params.turns)

    def draw(self, x: float, p: float, reference: float, action: float, t: float):
        pg = self.pygame
        prm = self.params
        surf = self.screen
        surf.fill((250, 250, 250))
        top, cx = 40, _WIDTH // 2 - 20
        pg.draw.rect(surf, (90, 90, 90), (cx - 70, top - 12, 140, 12))
        length = prm.rest_length - x
        bottom = top + length * self.scale
        # the braided muscle: a barrel whose waist follows the braid geometry
        d = self._muscle_diameter(length) * self.scale
        pts_l, pts_r = [], []
        for k in range(21):
            s = k / 20
            bulge = 0.35 + 0.65 * math.sin(math.pi * s)
            y = top + s * (bottom - top)
            pts_l.append((cx - 0.5 * d * bulge - 4, y))
            pts_r.append((cx + 0.5 * d * bulge + 4, y))
        pg.draw.polygon(surf, (70, 110, 170), pts_l + pts_r[::-1])
        pg.draw.lines(surf, (30, 50, 90), False, pts_l, 2)
        pg.draw.lines(surf, (30, 50, 90), False, pts_r, 2)
        # the mass
        mass_h = 0.06 * self.scale
        pg.draw.rect(surf, (60, 60, 60), (cx - 35, bottom, 70, mass_h))
        # reference: where the top of the mass should be
        y_ref = top + (prm.rest_length - reference) * self.scale
        pg.draw.line(surf, (220, 30, 30), (cx - 60, y_ref), (cx + 60, y_ref), 2)
        # end stops
        for xs in (0.0, prm.stroke):
            y = top + (prm.rest_length - xs) * self.scale
            pg.draw.line(surf, (150, 150, 150), (cx + 50, y), (cx + 70, y), 3)
        # pressure (gauge, share of supply) and valve opening bars
        frac_p = float(np.clip((p - prm.atmospheric_pressure) / (prm.supply_pressure - prm.atmospheric_pressure), 0, 1))
        bar_x, bar_h = _WIDTH - 60, _HEIGHT - 120
        pg.draw.rect(surf, (200, 200, 200), (bar_x, 60, 16, bar_h), 1)
        pg.draw.rect(surf, (40, 160, 80), (bar_x, 60 + bar_h * (1 - frac_p), 16, bar_h * frac_p))
        frac_a = float(np.clip(action / (prm.max_valve_area * 1e6), -1, 1))
        mid = 60 + bar_h / 2
        pg.draw.rect(surf, (200, 200, 200), (bar_x + 26, 60, 16, bar_h), 1)
        hgt = abs(frac_a) * bar_h / 2
        pg.draw.rect(surf, (200, 120, 30), (bar_x + 26, mid - hgt if frac_a > 0 else mid, 16, hgt))
        if self.human:
            pg.event.pump()
            pg.display.flip()
            self.clock.tick(self.fps)
            return None
        return np.transpose(np.array(pg.surfarray.pixels3d(surf)), axes=(1, 0, 2)).copy()

    def close(self) -> None:
        if self.human:
            self.pygame.display.quit()
