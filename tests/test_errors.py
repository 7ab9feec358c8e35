"""Every module's input error is an errors.InputError (one class to catch bad input)."""
import pytest

from fem_morph import (
    curvature,
    directors,
    inverse,
    meshing,
    metric,
    projector,
    revolution,
    scenes,
    shell,
    targets,
    userdata,
)
from fem_morph.errors import InputError
from fem_morph.inverse import axisym
from fem_morph.shell import morphoshell


@pytest.mark.parametrize("cls", [
    metric.MetricInputError, directors.DirectorDomainError, targets.TargetError,
    userdata.UserDataError, axisym.AxisymmetricInputError, curvature.CurvatureError,
    shell.ShellInputError, projector.ProjectorInputError, morphoshell.MorphoShellFileError,
    inverse.InverseInputError, meshing.MeshQualityError, revolution.RevolutionError,
    scenes.SceneError, scenes.RunConflict])
def test_input_errors_share_one_base(cls):
    assert issubclass(cls, InputError) and issubclass(cls, ValueError)


def test_a_bad_value_raises_an_input_error():
    # λ ≤ 0, a non-finite ν and an unknown target, through the modules' own checks
    for bad in (lambda: metric.check_lam(-0.5), lambda: metric.check_nu(float("inf")),
                lambda: targets.analytic_map("torus", {})):
        with pytest.raises(InputError):
            bad()
