"""A controller FMU whose names are not the interface's, and its name-mapping file (for tests).

The saturated PD of ``fmus_for_tests/ot_pd_controller.py`` with its inputs renamed ``att_roll``,
``att_pitch``, ``att_yaw``, ``rate_x`` .. ``rate_z`` (no reference inputs) and its outputs
``cmd_x`` .. ``cmd_z``: a foreign controller as another laboratory would bring it.
"""

from __future__ import annotations

import sys
from pathlib import Path

SOURCES = Path(__file__).parent / "fmus_for_tests"

#: interface name -> the renamed controller's (the gains mapped too: k_p -> gain_angle, k_d -> gain_rate)
NAMES = (("phi", "att_roll"), ("theta", "att_pitch"), ("psi", "att_yaw"), ("w_x", "rate_x"), ("w_y", "rate_y"),
         ("w_z", "rate_z"), ("u_x", "cmd_x"), ("u_y", "cmd_y"), ("u_z", "cmd_z"))
GAINS = (("k_p", "gain_angle"), ("k_d", "gain_rate"))


def build_renamed_pd(folder: Path, class_name: str, gains: bool = False) -> tuple[Path, Path]:
    """Build the renamed PD as ``class_name`` into ``folder``; returns ``(fmu, names.toml)``, the mapping of
    :data:`NAMES` (and :data:`GAINS` with ``gains``)."""
    from pythonfmu.builder import FmuBuilder

    text = (SOURCES / "ot_pd_controller.py").read_text()
    text = (text.replace("class OtSaturatedPD", f"class {class_name}")
            .replace('_ANGLES = ("phi", "theta", "psi")', '_ANGLES = ("att_roll", "att_pitch", "att_yaw")')
            .replace('tuple(f"w_{x}" for x in _AXES) + tuple(f"{a}_ref" for a in _ANGLES)',
                     'tuple(f"rate_{x}" for x in _AXES)')
            .replace('getattr(self, a) - getattr(self, f"{a}_ref")', "getattr(self, a)")
            .replace('getattr(self, f"w_{x}")', 'getattr(self, f"rate_{x}")')
            .replace('Real(f"u_{x}"', 'Real(f"cmd_{x}"'))
    module = class_name.lower()
    script = folder / f"{module}.py"
    script.write_text(text)
    fmu = Path(FmuBuilder.build_FMU(script, dest=folder, project_files=[]))
    sys.modules.pop(module, None)
    names = folder / f"{module}_names.toml"
    names.write_text("[variables]\n" + "".join(f'{o} = "{t}"\n' for o, t in NAMES + (GAINS if gains else ())))
    return fmu, names
