"""Case ids of the committed full-size studies stay stable when the configuration grows.

``docs/results/NAME/cases/<case-id>.nc`` are hours of computation. A case id hashes the case's
configuration, so a new configuration field would silently give every case a new id and make
``polypwfs reproduce`` recompute them all, unless the field is registered in
``polypwfs.sweep.spec.LATER_FIELDS`` with the condition under which it acts (docs/sweeps.md,
"Case identity"). This test expands each shipped full-size spec with the current code and
requires every committed case file to be one of its cases, with the same coordinates and seed.
"""

import json
from pathlib import Path

import pytest
import xarray as xr
import yaml

from polypwfs.studies import get_study
from polypwfs.sweep import expand_cases, load_spec
from polypwfs.sweep.spec import LATER_FIELDS

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results"
COMMITTED = sorted(p.parent.parent.name for p in RESULTS.glob("*/cases/*.nc")) if RESULTS.is_dir() else []
STUDIES = sorted(set(COMMITTED))


@pytest.mark.skipif(not STUDIES, reason="no committed full-size case files (docs/results/*/cases)")
@pytest.mark.parametrize("name", STUDIES)
def test_committed_cases_keep_their_ids(name):
    study = get_study(name)
    spec, root = load_spec(study.spec("full"))
    cases = {c.case_id: c for c in expand_cases(spec, root)}
    files = sorted((RESULTS / name / "cases").glob("*.nc"))
    missing = [f.stem for f in files if f.stem not in cases]
    assert not missing, f"{name}: {len(missing)} of {len(files)} committed cases have no id in the current spec"
    for f in files[:3]:  # the id is that of the stored configuration, not a coincidence
        with xr.open_dataset(f) as ds:
            stored = yaml.safe_load(ds.attrs["config"])
            coords, seed = json.loads(ds.attrs["coords"]), int(ds.attrs["seed"])
        case = cases[f.stem]
        assert case.config.seed == seed
        for k, v in coords.items():
            assert json.dumps(case.si[k]) == json.dumps(v), (name, k)
        # the stored configuration is the full one of its day: a later field it lacks must be
        # one that cannot act on the case (so the id could leave it out)
        current = case.config.to_dict()
        for field, acts in LATER_FIELDS.items():
            section, key = field.split(".", 1)
            if key not in stored[section]:
                assert not acts(current), f"{name}: {field} acts on {f.stem} but its stored configuration lacks it"
                current[section].pop(key)
        assert current == stored


def test_a_later_field_enters_the_id_where_it_acts():
    """``optical_gain.max_gain_drop`` acts only with PSF-source compensation: changing it there
    changes the id; elsewhere it does not (and an unregistered change always does)."""
    base = {"name": "t", "base": "demo", "set": {"optical_gain.tracking": True, "run.duration": "0.5 s"}}

    def case_id(**changes):
        spec = {**base, "set": {**base["set"], **changes}}
        (case,) = expand_cases(*load_spec(spec))
        return case.case_id

    assert "optical_gain.max_gain_drop" in LATER_FIELDS
    tracker = {"optical_gain.compensation": True, "optical_gain.source": "tracker"}
    psf = {"optical_gain.compensation": True, "optical_gain.source": "psf"}
    assert case_id(**tracker) == case_id(**tracker, **{"optical_gain.max_gain_drop": 0.5})
    assert case_id(**psf) != case_id(**psf, **{"optical_gain.max_gain_drop": 0.5})
    assert case_id(**tracker) != case_id(**tracker, **{"optical_gain.gain_max": 2.0})


def test_the_pyramid_kernel_enters_the_id_only_when_chosen():
    """``pyramid_kernel: numba`` (round-off apart from numpy) gives new ids; the default keeps
    the ids of the cases computed before the option existed."""
    spec = {"name": "t", "base": "demo", "set": {"run.duration": "0.5 s"}}
    (default,) = expand_cases(*load_spec(spec))
    (numpy,) = expand_cases(*load_spec({**spec, "pyramid_kernel": "numpy"}))
    (numba,) = expand_cases(*load_spec({**spec, "pyramid_kernel": "numba"}))
    assert default.case_id == numpy.case_id != numba.case_id
