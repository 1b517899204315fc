"""The HDF5 artifact: schema, round trip, atomic writes, refusal of stale or foreign files."""

from __future__ import annotations

from dataclasses import replace

import h5py
import numpy as np
import pytest
from conftest import ARTIFACT, CONFIGS

from rnmpct_cli.errors import ArtifactError
from rnmpct_cli.io import SCHEMA_VERSION, diff_artifacts, load_design, save_design


def test_reference_artifact_has_the_documented_datasets(spec) -> None:
    n, m, r, N = spec.n, spec.m, spec.r, spec.horizon
    with h5py.File(ARTIFACT, "r") as h:
        assert h.attrs["schema_version"] == SCHEMA_VERSION
        assert len(h.attrs["spec_sha256"]) == 64
        assert h.attrs["spec_text"] == (CONFIGS / "four_tank.yaml").read_text()
        shapes = {
            "lipschitz/L_x": (n, n),
            "lipschitz/L_v": (n, m),
            "lipschitz/L_w": (n, r),
            "tubes/F": (N + 1, n),
            "tubes/R": (N + 1, n),
            "terminal/K": (m, n),
            "terminal/P": (n, n),
            "terminal/rho": (),
        }
        for name, shape in shapes.items():
            assert h[name].shape == shape, name
        assert h["setpoints/A"].shape[1] == spec.p
        assert h["setpoints/vertices"].shape[1] == spec.p
        for group in ("lipschitz", "tubes", "terminal", "setpoints"):
            assert "method" in h[group].attrs, group
        assert h["terminal/K"].attrs["axes"] == "u x"


def test_round_trip(reference, tmp_path) -> None:
    path = tmp_path / "copy.h5"
    save_design(path, reference)
    back = load_design(path)
    np.testing.assert_array_equal(back.gain.K, reference.gain.K)
    np.testing.assert_array_equal(back.lipschitz.L_x, reference.lipschitz.L_x)
    np.testing.assert_array_equal(back.tubes.R, reference.tubes.R)
    np.testing.assert_array_equal(back.setpoints.polytope.A, reference.setpoints.polytope.A)
    assert back.level.rho == reference.level.rho
    assert back.lipschitz.method == reference.lipschitz.method
    assert diff_artifacts(path, ARTIFACT) == []


def test_diff_names_the_dataset_that_differs(reference, tmp_path) -> None:
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    save_design(a, reference)
    lt = reference.lipschitz
    save_design(b, replace(reference, lipschitz=replace(lt, L_x=lt.L_x * (1 + 1e-3))))
    rows = diff_artifacts(a, b)
    assert [name for name, _ in rows] == ["/lipschitz/L_x"]
    rel = float(rows[0][1].split("max rel diff ")[1])
    assert rel == pytest.approx(1e-3, rel=0.01)
    assert diff_artifacts(a, b, rtol=1e-2) == []


def test_failed_write_leaves_nothing_behind(reference, tmp_path) -> None:
    path = tmp_path / "d.h5"

    class Boom(RuntimeError):
        pass

    bad = replace(reference, gain=replace(reference.gain, K=object()))  # not storable
    with pytest.raises((TypeError, ValueError, Boom)):
        save_design(path, bad)
    assert list(tmp_path.iterdir()) == []
    # an existing artifact survives a failed rewrite untouched
    save_design(path, reference)
    before = path.read_bytes()
    with pytest.raises((TypeError, ValueError)):
        save_design(path, bad)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.h5"]


def test_stale_and_foreign_files_are_refused(reference, tmp_path) -> None:
    path = tmp_path / "d.h5"
    save_design(path, reference)
    with h5py.File(path, "a") as h:
        h.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(ArtifactError, match="schema version"):
        load_design(path)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as h:
        h["x"] = 1
    with pytest.raises(ArtifactError, match="not an rnmpct design"):
        load_design(other)
    text = tmp_path / "t.h5"
    text.write_text("hello")
    with pytest.raises(ArtifactError, match="not an HDF5"):
        load_design(text)
    spec2 = tmp_path / "s.yaml"
    spec2.write_text((CONFIGS / "four_tank.yaml").read_text() + "\n# edited\n")
    with pytest.raises(ArtifactError, match="another spec"):
        load_design(ARTIFACT, spec2)


def test_two_fresh_writes_differ_in_digest_not_in_diff(reference, tmp_path) -> None:
    """Another time stamp, another digest: `diff` compares datasets and stays quiet."""
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    save_design(a, replace(reference, created="2026-01-01T00:00:00+00:00"))
    save_design(b, replace(reference, created="2026-01-02T00:00:00+00:00"))
    with h5py.File(a, "r") as ha, h5py.File(b, "r") as hb:
        assert ha.attrs["content_sha256"] != hb.attrs["content_sha256"]
    assert diff_artifacts(a, b, rtol=0, atol=0) == []
    assert load_design(a).created != load_design(b).created


def test_a_scaled_design_round_trips_and_a_w_bar_changed_in_memory_is_refused(
    reference, tmp_path
) -> None:
    """A design of a ``scaled_spec`` copy embeds the scaled spec's text and loads with its
    w̄; a design whose w̄ was changed in memory alone (its text still the file's) would be
    refused on reading (its tubes below L_w w̄): save_design says so and writes nothing."""
    from rnmpct_cli.design import scaled_spec

    small = scaled_spec(reference.spec, 0.5)
    d = replace(reference, spec=small)
    out = tmp_path / "scaled.h5"
    save_design(out, d)
    back = load_design(out)
    assert np.array_equal(back.spec.w_bar, small.w_bar) and back.spec.sha256 == small.sha256
    out.unlink()
    edited = replace(reference, spec=replace(reference.spec, w_bar=2.0 * reference.spec.w_bar))
    with pytest.raises(ValueError, match="w_bar"):
        save_design(out, edited)
    assert list(tmp_path.iterdir()) == []
