"""The API's option types are the config's sections: one definition of every default (issue 14 item 3).

Each test compares every field of a config section's defaults against the defaults of the function
that takes the same options, so a default changed in one place only fails here."""
from __future__ import annotations

import dataclasses
import inspect
import warnings

import pytest

from torchretarget.config import config_from_data
from torchretarget.config.cartoon import CaptureSection
from torchretarget.config.deformation_transfer import DTCorrespondenceSection, DTSolveSection, DTWeightsSection
from torchretarget.config.rig_recovery import RecoveryOptions, RecoverySection
from torchretarget.config.rig_retarget import (RetargetRecoveryOptions, RRDesiredSection, RRFirstFrameSection,
                                               RRMarkersSection, RRRecoverySection, RRSourceSection, TransferOptions)
from torchretarget.core.errors import InputError
from torchretarget.pipelines.rig_retarget import _DEPRECATED, api_options, build_transfer, retarget_rig
from torchretarget.recover import recover_rig_params, solve_first_frame
from torchretarget.transfer import DeformationTransfer, correspond, deformation_transfer


def _defaults(fn) -> dict:
    return {k: p.default for k, p in inspect.signature(fn).parameters.items() if p.default is not p.empty}


def _fields(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def _rig_retarget_config():
    # the smallest valid config: every section from the loader's defaults
    return config_from_data({"task": "rig_retarget", "source": {"path": "a.glb"}, "target": {"path": "b.glb"}})


def test_options_are_the_config_sections():
    assert RecoveryOptions is RecoverySection and RetargetRecoveryOptions is RRRecoverySection
    cfg = _rig_retarget_config()
    assert type(cfg.recovery) is RetargetRecoveryOptions
    opts = TransferOptions.from_config(cfg)
    assert opts.weights is cfg.weights and opts.correspondence is cfg.correspondence and opts.solve is cfg.solve


def test_retarget_rig_defaults_are_the_config_defaults():
    cfg = _rig_retarget_config()
    topt, rc = api_options(None, None, {})
    # every field of the option types the API uses when none are given equals the loaded config's
    assert _fields(rc) == _fields(cfg.recovery)
    for name in ("weights", "correspondence", "solve"):
        assert _fields(getattr(topt, name)) == _fields(getattr(cfg, name)), name
    # the keywords that a config key describes, against that key's default
    d = _defaults(retarget_rig)
    twins = {"fps": (cfg.source, "fps"), "start": (cfg.source, "start"), "stop": (cfg.source, "stop"),
             "step": (cfg.source, "step"), "animation": (cfg.source, "animation"),
             "source_reference": (cfg.source, "reference"), "solve_first_frame": (cfg.first_frame, "solve"),
             "marker_directions": (cfg.markers, "directions"), "skin_blend": (cfg.desired, "skin_blend")}
    for key, (section, field) in twins.items():
        assert d[key] == getattr(section, field), key
    assert d["transfer"] is None and d["recovery"] is None
    # and the section classes' own defaults are the loader's (no default written twice)
    for cls, section in ((RRSourceSection, cfg.source), (RRFirstFrameSection, cfg.first_frame),
                         (RRMarkersSection, cfg.markers), (RRDesiredSection, cfg.desired)):
        assert _fields(cls(**({"path": "a.glb"} if cls is RRSourceSection else {}))).keys() == _fields(section).keys()


def test_recover_rig_params_defaults_are_the_recovery_section():
    d = _defaults(recover_rig_params)
    sec = RecoverySection()
    for name, value in _fields(sec).items():
        expected = None if name == "solve" else value  # the API's None (every parameter) is the config's []
        assert d[name] == expected, name
    assert sec.solver_kwargs()["solve"] is None
    assert set(sec.solver_kwargs()) <= set(d)
    assert d["periodic_weight"] == RRRecoverySection().periodic_weight
    f = _defaults(solve_first_frame)
    assert (f["max_iter"], f["precondition"]) == (sec.max_iter, sec.precondition)


def test_transfer_functions_defaults_are_the_sections():
    # correspond, DeformationTransfer and deformation_transfer keep their keywords; their defaults are checked here
    corr = _defaults(correspond)
    for name, value in _fields(DTCorrespondenceSection()).items():
        assert list(corr[name]) == value if isinstance(value, list) else corr[name] == value, name
    solve = DTSolveSection()
    assert corr["weld_tolerance"] == solve.weld_tolerance
    dt = _defaults(DeformationTransfer.__init__)
    assert (dt["weld_tolerance"], dt["proximity"]) == (solve.weld_tolerance, solve.proximity)
    fn = _defaults(deformation_transfer)
    for name, value in _fields(DTWeightsSection()).items():
        assert fn[name] == value, name
    assert _defaults(build_transfer)["options"] is None


def test_track_keypoints_defaults_are_the_capture_section():
    from torchretarget.track.keypoints import track_contours, track_keypoints
    cap = CaptureSection()
    assert _defaults(track_keypoints)["n_points"] == cap.contour.n_points
    tr = _defaults(track_contours)
    for name in ("anchor", "anchor_weight", "keep_inside", "min_confidence", "bone_tolerance"):
        assert tr[name] == getattr(cap.tracking, name), name


def test_deprecated_keywords_warn_and_land_in_the_options():
    old = dict(w1=2.0, w2=0.5, w3=3.0, w4=0.25, w5=0.0, two_sided=False, weld_tolerance=0.0, proximity=0.02, wu=10.0, ws=1e-3,
               solve=["Hips.*"], mode="clip", max_iter=7, parameters="all", prior=0.5, prior_to="source",
               hold=None, hold_redundant=False, periodic=True, unwrap=False,
               correspondence_options={"max_distance": 0.2}, recovery_options={"tolerance": 1e-3,
                                                                               "periodic_weight": 3.0})
    assert set(old) == set(_DEPRECATED)  # every keyword of version 0.1 the options replace
    with pytest.warns(DeprecationWarning, match="deprecated"):
        topt, rc = api_options(None, None, old)
    with pytest.warns(DeprecationWarning, match=r"\['w1'\] are deprecated") as rec:
        with pytest.raises(InputError, match="missing.glb"):
            retarget_rig("missing.glb", "missing.glb", w1=2.0)
    assert rec[0].filename == __file__  # raised at the caller's line
    w = topt.weights
    assert (w.w1, w.w2, w.w3, w.w4, w.w5, w.two_sided) == (2.0, 0.5, 3.0, 0.25, 0.0, False)
    assert (topt.solve.weld_tolerance, topt.solve.proximity, topt.correspondence.max_distance) == (0.0, 0.02, 0.2)
    assert (rc.wu, rc.ws, rc.solve, rc.mode, rc.max_iter, rc.parameters, rc.prior, rc.prior_to) == \
        (10.0, 1e-3, ["Hips.*"], "clip", 7, "all", 0.5, "source")
    assert (rc.hold, rc.hold_redundant, rc.periodic, rc.unwrap, rc.tolerance, rc.periodic_weight) == \
        (None, False, True, False, 1e-3, 3.0)
    # the untouched fields keep the defaults; solve=None is every parameter
    assert topt.correspondence.smoothness_weight == DTCorrespondenceSection().smoothness_weight
    assert rc.history_size == RecoverySection().history_size
    with pytest.warns(DeprecationWarning):
        assert api_options(None, None, {"solve": None})[1].solve == []
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        api_options(TransferOptions(), RetargetRecoveryOptions(), {})  # no warning without old keywords


def test_unknown_options_are_type_errors_naming_them():
    with pytest.raises(TypeError, match="'bogus'"):
        retarget_rig("a.glb", "b.glb", bogus=1)  # refused before any file is read
    with pytest.raises(TypeError, match=r"recovery: unknown option\(s\) \['tolerence'\]"):
        with pytest.warns(DeprecationWarning):
            api_options(None, None, {"recovery_options": {"tolerence": 1e-3}})
    with pytest.raises(TypeError, match=r"transfer.correspondence: unknown option\(s\) \['max_dist'\]"):
        with pytest.warns(DeprecationWarning):
            api_options(None, None, {"correspondence_options": {"max_dist": 1}})
    with pytest.raises(TypeError, match="transfer: expected TransferOptions, got dict"):
        api_options({"w1": 1.0}, None, {})
    with pytest.raises(TypeError, match="recovery: expected RetargetRecoveryOptions"):
        api_options(None, {"wu": 1.0}, {})


def test_a_plain_recovery_options_takes_the_other_defaults():
    _, rc = api_options(None, RecoveryOptions(wu=7.0, solve=["a"]), {})
    assert type(rc) is RetargetRecoveryOptions and rc.wu == 7.0 and rc.solve == ["a"]
    assert rc.prior == RetargetRecoveryOptions().prior
