"""What the API shows its caller (issue 14 item 8): warnings at the caller's line, no progress bars by default."""
from __future__ import annotations

import inspect
import warnings

import numpy as np
import torch

from torchretarget.core.errors import RetargetWarning, warn
from torchretarget.mesh2d import triangulate_silhouette
from torchretarget.transfer import DeformationTransfer, TransferWeights
from torchretarget.transfer.correspondence import identity_correspondence


def _caught(call):
    """Run ``call`` (a lambda: the API call is made on the lambda's line) and return its RetargetWarnings."""
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        call()
    return [w for w in record if issubclass(w.category, RetargetWarning)]


def test_direct_call_points_at_its_caller():
    def user_code():
        warn("plain")  # no torchretarget frame in between: this line itself
        return inspect.currentframe().f_lineno - 1
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        line = user_code()
    assert [(w.filename, w.lineno, w.category) for w in record] == [(__file__, line, RetargetWarning)]


def test_nested_library_warning_names_the_test_line():
    # Two separate squares: the smaller is dropped in a private helper two calls down.
    mask = np.zeros((40, 60), bool)
    mask[5:35, 5:35] = True
    mask[10:20, 45:55] = True
    line = inspect.currentframe().f_lineno + 1
    record = _caught(lambda: triangulate_silhouette(mask))
    assert any("separate regions" in str(w.message) for w in record)
    assert {(w.filename, w.lineno) for w in record} == {(__file__, line)}


def test_warning_from_a_constructor_names_the_test_line():
    v = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=torch.float64)
    f = torch.tensor([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    bad = torch.cat([f, torch.tensor([[0, 0, 1]])])  # a repeated vertex: degenerate
    corr = identity_correspondence(v, f)
    corr.n_target_triangles = bad.shape[0]
    line = inspect.currentframe().f_lineno + 1
    record = _caught(lambda: DeformationTransfer(v, f, v, bad, corr, TransferWeights(w5=0.0)))
    assert any("degenerate triangles" in str(w.message) for w in record)
    assert {(w.filename, w.lineno) for w in record} == {(__file__, line)}


def test_warning_two_package_calls_down_names_the_test_line():
    # deformation_transfer -> correspond -> prepare_mesh: a fixed stacklevel pointed into deformation_transfer.
    from torchretarget.transfer import deformation_transfer
    v = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=torch.float64)
    f = torch.tensor([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    bad = torch.cat([f, torch.tensor([[0, 0, 1]])])
    line = inspect.currentframe().f_lineno + 1
    record = _caught(lambda: deformation_transfer(v, v[None], f, v, bad, markers=[[0, 0], [1, 1], [2, 2], [3, 3]]))
    assert len(record) == 2 and all("degenerate triangles" in str(w.message) for w in record)
    assert {(w.filename, w.lineno) for w in record} == {(__file__, line)}


def _public_functions_with_progress():
    """(qualified name, default of ``progress``) of every function and method in the package that takes it."""
    import importlib
    import pkgutil

    import torchretarget
    found = {}
    for info in pkgutil.walk_packages(torchretarget.__path__, "torchretarget."):
        if info.name.endswith("__main__"):  # running it is the CLI
            continue
        module = importlib.import_module(info.name)
        for name, obj in vars(module).items():
            members = [(name, obj)]
            if inspect.isclass(obj):
                members += [(f"{name}.{m}", f) for m, f in vars(obj).items() if inspect.isfunction(f)]
            for qual, fn in members:
                if (inspect.isfunction(fn) and fn.__module__ == info.name and not qual.split(".")[-1].startswith("_")
                        and "progress" in inspect.signature(fn).parameters):
                    found[f"{info.name}.{qual}"] = inspect.signature(fn).parameters["progress"].default
    return found


def test_api_progress_is_off_by_default():
    found = _public_functions_with_progress()
    assert "torchretarget.recover.recovery.recover_rig_params" in found  # the walk reaches the API
    # None only where a config run's ``run.progress`` decides (the config path).
    on = {name: d for name, d in found.items() if d is not False and d is not None}
    assert on == {}


def test_api_call_draws_no_bar(capsys):
    from torchretarget.transfer import deformation_transfer
    v = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=torch.float64)
    f = torch.tensor([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    out = deformation_transfer(v, torch.stack([v, 1.5 * v]), f, v, f, correspondence=identity_correspondence(v, f))
    assert out.shape == (2, 4, 3)
    assert capsys.readouterr().err == ""
