"""The synthetic face: a parametric 3D head rendered on the CPU, with exact 68-point labels.

    params = sample_face(rng)
    img, pts, info = render(params, width=160, height=160, face_px=90, center=None, rng=rng)
    sf = SyntheticFace(width=640, height=480, fps=30, seed=0); image, truth = sf.frame(i)

See docs/renderer.md.
"""

from .head import Expression, Identity
from .scene import FaceParams, Lighting, Look, Scene, neutral_face, render, sample_face

__all__ = ["FaceParams", "Identity", "Expression", "Look", "Lighting", "Scene", "sample_face", "render", "neutral_face"]

try:  # the animated source arrives after the renderer
    from .animation import SyntheticFace  # noqa: F401
    __all__.append("SyntheticFace")
except ImportError:  # pragma: no cover
    pass
