"""msmtn_mj: FEM-exact mass-spring membranes (MSMTN) for MuJoCo scenes.

Build a membrane, identify its springs, solve it statically against the FEM reference, or put it in a
MuJoCo scene whose passive callback supplies its forces.
"""

from msmtn_mj.mujoco_version import check_mujoco_version

check_mujoco_version()  # before anything reads MuJoCo's structs: a clear ImportError outside the tested versions

from msmtn_mj.advice import advise, advise_membrane
from msmtn_mj.damping import Damping
from msmtn_mj.elastic.fem import LinearFem, StVKFem, cst_stiffness
from msmtn_mj.elastic.forces import SPRING_MODELS, SpringModel
from msmtn_mj.elastic.hyperelastic import HyperelasticFem
from msmtn_mj.elastic.identification import lloyd_constants, spring_constants, vangelder_constants
from msmtn_mj.loads import pressure_forces
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.prestress import Prestress
from msmtn_mj.rubber import Gent, MooneyRivlin, NeoHookean, Ogden
from msmtn_mj.runtime.contact_coupling import ContactCouplingWarning
from msmtn_mj.runtime.divergence import DivergenceError, DivergenceGuard
from msmtn_mj.runtime.host_settings import CallbackReplacedError, HostSettingError, HostSettingWarning
from msmtn_mj.runtime.install import install
from msmtn_mj.runtime.loading import load
from msmtn_mj.runtime.membrane import Membrane, membranes_from_model
from msmtn_mj.runtime.python.callback import MembraneForces
from msmtn_mj.runtime.python.implicit import ImplicitStep
from msmtn_mj.runtime.simulation import Simulation
from msmtn_mj.runtime.stability import (
    UnstableTimestepWarning,
    check_timestep,
    stable_timestep,
    stable_timestep_for_model,
)
from msmtn_mj.scene.contact import Contact
from msmtn_mj.scene.mjcf import compile_spec
from msmtn_mj.scene.spec import MembraneSpec, add_membrane, read_membranes
from msmtn_mj.statics import MODELS, ConvergenceError, SolveReport, register_model, solve_static
from msmtn_mj.volume_control import VolumePath, solve_volume
from msmtn_mj.volume_law import GasLaw, VolumeTarget

__all__ = [
    "MODELS",
    "SPRING_MODELS",
    "CallbackReplacedError",
    "Contact",
    "ContactCouplingWarning",
    "ConvergenceError",
    "Damping",
    "DivergenceError",
    "DivergenceGuard",
    "GasLaw",
    "Gent",
    "HostSettingError",
    "HostSettingWarning",
    "HyperelasticFem",
    "ImplicitStep",
    "LinearFem",
    "Material",
    "Membrane",
    "MembraneForces",
    "MembraneSpec",
    "Mesh",
    "MooneyRivlin",
    "NeoHookean",
    "Ogden",
    "Prestress",
    "Simulation",
    "SolveReport",
    "SpringModel",
    "StVKFem",
    "UnstableTimestepWarning",
    "VolumePath",
    "VolumeTarget",
    "add_membrane",
    "advise",
    "advise_membrane",
    "check_timestep",
    "compile_spec",
    "cst_stiffness",
    "install",
    "install_native",
    "load",
    "lloyd_constants",
    "membranes_from_model",
    "pressure_forces",
    "read_membranes",
    "register_model",
    "run_scene",
    "solve_static",
    "solve_volume",
    "spring_constants",
    "stable_timestep",
    "stable_timestep_for_model",
    "vangelder_constants",
]


def __getattr__(name: str):
    """Three names on first use, which ``import msmtn_mj`` does not load.

    ``install_native`` imports numba (about a second); ``run_scene`` is the command line's runner
    (:mod:`msmtn_mj.app`, with the benches), which the package's import leaves out; ``warp`` is
    :mod:`msmtn_mj.warp`, membranes in MuJoCo Warp's batched worlds (the optional ``[warp]`` extra).
    """
    if name == "install_native":
        from msmtn_mj.runtime.native import install_native

        return install_native
    if name == "run_scene":
        from msmtn_mj.app.runner import run_scene

        return run_scene
    if name == "warp":
        import msmtn_mj.warp as warp

        return warp
    raise AttributeError(f"module 'msmtn_mj' has no attribute {name!r}")
