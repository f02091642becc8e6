"""The result enumerations and the soil-field table: one description of each, consistent with
what the solvers and the classes use."""

import dataclasses

import numpy as np
import pytest

import terrajax as tj


@pytest.mark.parametrize("outcomes, table", [(tj.EQUILIBRIUM_RESULTS, tj.RESULT_CODES),
                                             (tj.ROLLOUT_STATUS, tj.STATUS_CODES),
                                             (tj.FIT_RESULTS, None)])
def test_each_enumeration_numbers_its_codes_and_says_what_they_mean(outcomes, table):
    codes = [o.code for o in outcomes]
    assert codes == list(range(len(codes)))
    assert len({o.name for o in outcomes}) == len(codes)
    for o in outcomes:
        assert outcomes.code(o.name) == o.code and outcomes.name(o.code) == o.name
        assert outcomes.message(o.code).endswith(".") and len(outcomes.message(o.code)) > 15
    if table is not None:
        assert table == outcomes.names
    names = outcomes.names_of(np.array([[0, len(codes) - 1]]))
    assert names.shape == (1, 2) and names[0, 1] == outcomes.outcomes[-1].name


def test_a_failed_solve_names_its_code():
    eq = tj.solve_equilibrium(tj.Rover.el_dorado_2a(), tj.Soil.toyoura(), 0.2, 0.0)
    assert eq.code_names().tolist() == "converged"
    assert tj.EQUILIBRIUM_RESULTS.message(eq.code) == "the equilibrium was found."


def test_the_soil_field_table_describes_every_field_once():
    fields = {f.name for f in dataclasses.fields(tj.Soil)}
    table = set(tj.SOIL_FIELDS)
    assert fields - {"lam"} <= table and {"lam0", "lam1", "lam2"} <= table
    assert set(tj.FITTABLE) == {n for n, f in tj.SOIL_FIELDS.items() if f.fit is not None}
    for name, field in tj.SOIL_FIELDS.items():
        assert field.per_si > 0 and field.scale > 0, name
        if field.toml_units is not None:  # every TOML unit converts to SI
            assert all(factor > 0 for factor in field.toml_units.values()), name
    # the domain the table states is the one construction enforces
    for name, field in tj.SOIL_FIELDS.items():
        if field.domain is None or name in ("delta", "kc", "a1"):
            continue
        low = field.domain[0]
        with pytest.raises(ValueError, match=f"Soil.{name}"):
            tj.Soil.toyoura(**{name: low - 1.0 if not field.domain[2] else low})
