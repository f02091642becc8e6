import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import terrajax as tj


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("k", 0.0, "Soil.k = 0 m is outside the allowed range (0 m, inf)"),
        ("rho", -1.0, "Soil.rho"),
        ("n", 0.0, "Soil.n"),
        ("phi", 0.0, "Soil.phi"),
        ("phi", math.pi / 2, "Soil.phi"),
        ("delta", -0.1, "Soil.delta"),
        ("delta", 0.8, "cannot exceed phi"),
        ("c", -5.0, "Soil.c"),
        ("ca", -1.0, "Soil.ca"),
        ("kphi", -2.0, "Soil.kphi"),
        ("gravity", 0.0, "Soil.gravity"),
        ("k", float("nan"), "finite"),
    ],
)
def test_soil_rejects_impossible_values(field, value, words):
    with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(")", r"\)")):
        tj.Soil.toyoura(**{field: value})


def test_soil_lam_must_be_sequence():
    with pytest.raises(ValueError, match="sequence of polynomial coefficients"):
        tj.Soil.toyoura(lam=0.8)


@pytest.mark.parametrize("field", ["radius", "width"])
@pytest.mark.parametrize("value", [0.0, -0.1])
def test_wheel_rejects_non_positive(field, value):
    kwargs = dict(radius=0.1, width=0.1)
    kwargs[field] = value
    with pytest.raises(ValueError, match=f"Wheel.{field}"):
        tj.Wheel(**kwargs)


def test_toyoura_is_table_3():
    soil = tj.Soil.toyoura()
    assert float(soil.phi) == pytest.approx(math.radians(38))
    assert float(soil.kphi) == pytest.approx(122.73)
    assert float(soil.n) == pytest.approx(1.703)
    assert float(soil.k) == pytest.approx(0.0283)
    # λ(s) of docs/model.md: 0.82 at s = 0, minimum 0.36 near s = 0.46, 0.97 at s = 1.
    lam = soil.exit_angle_coefficient(jnp.array([0.0, 0.4634, 1.0]))
    assert float(lam[0]) == pytest.approx(0.8151)
    assert float(lam[1]) == pytest.approx(0.3634, abs=1e-3)
    assert float(lam[2]) == pytest.approx(0.969, abs=1e-3)


def test_soil_is_a_pytree_that_traces_without_validation():
    soil = tj.Soil.toyoura()

    def f(k):
        return soil.replace(k=k).k * 2.0

    assert float(jax.grad(f)(0.03)) == 2.0
    batched = jax.vmap(lambda k: soil.replace(k=k))(jnp.array([0.01, 0.02]))
    assert batched.k.shape == (2,)


def test_quadrature_validation():
    with pytest.raises(ValueError, match="Quadrature.n_y"):
        tj.Quadrature(n_y=1)


# --- rovers and soils as TOML files -------------------------------------------------------

PRESETS = __import__("pathlib").Path(tj.__file__).parent / "presets"
DATA = __import__("pathlib").Path(__file__).parents[1] / "data"


def _same(a, b):
    import numpy as np

    leaves_a, leaves_b = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(leaves_a) == len(leaves_b) and all(
        np.array_equal(x, y) for x, y in zip(leaves_a, leaves_b, strict=True))


@pytest.mark.parametrize("kind, name", [("rover", n) for n in ("el_dorado_2a", "el_dorado_2b")]
                         + [("soil", n) for n in ("toyoura", "cohesive_sand",
                                                   "regolith_simulant")])
def test_toml_round_trip_of_every_preset_and_the_shipped_files(kind, name, tmp_path):
    """`from_toml(to_toml(x))` gives back exactly x for every preset, and the package's
    presets (`terrajax/presets/`, the templates of `terrajax init`) hold them written out."""
    from terrajax._presets import ROVER_PRESETS, SOIL_PRESETS

    cls, presets = (tj.Rover, ROVER_PRESETS) if kind == "rover" else (tj.Soil, SOIL_PRESETS)
    value = presets[name]()
    path = tmp_path / f"{name}.toml"
    value.to_toml(path, name=name)
    assert _same(cls.from_toml(path), value)
    assert _same(cls.from_toml(PRESETS / f"{name}.toml"), value)


def test_toml_accepts_other_units_and_keeps_the_values(tmp_path):
    path = tmp_path / "rover.toml"
    path.write_text("mass_kg = 30\nlu_mm = 275\nld_mm = 275\nlh_mm = 187\ntread_mm = 550\n"
                    "wheelbase_m = 0.6\nroll_min_deg = 0\nroll_max_deg = 20\n"
                    "[wheel]\nradius_mm = 100\nwidth_m = 0.1\n")
    rover = tj.Rover.from_toml(path)
    assert float(rover.tread) == pytest.approx(0.55, rel=1e-15)
    assert float(rover.roll_max) == pytest.approx(math.radians(20), rel=1e-15)
    assert float(rover.wheel.radius) == pytest.approx(0.1, rel=1e-15)


@pytest.mark.parametrize("change, words", [
    (("tread_m = 0.55\n", ""), "missing key 'tread_m' (the tread)"),
    (("mass_kg = 23.8\n", "mass_kg = 23.8\ncolour = 3\n"), "unknown key 'colour'"),
    (("mass_kg = 23.8\n", "mass_lb = 52.5\n"), "wrong unit for the rover's mass: use one of "
                                               "mass_kg"),
    (("radius_m = 0.1\n", "radius_m = -0.1\n"), "Wheel.radius = -0.1 m is outside"),
    (("lh_m = 0.187\n", 'lh_m = "high"\n'), "key 'lh_m' must be a number, got 'high'"),
    (("tread_m = 0.55\n", "tread_m = = 0.55\n"), "not valid TOML"),
])
def test_malformed_rover_files_give_one_clear_line_and_exit_2(change, words, tmp_path,
                                                            capsys, monkeypatch):
    """Each malformed file: an InputError naming the file and the key, and from the command
    line (its `main`, in this process) one line on stderr, exit code 2, nothing written."""
    from terrajax.cli import main

    monkeypatch.setenv("TERRAJAX_CACHE_DIR", "")  # no persistent cache from this process
    text = tj.Rover.el_dorado_2a().to_toml()
    text = "\n".join(line.split("  #")[0] for line in text.splitlines()) + "\n"
    old, new = change
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new))
    with pytest.raises(tj.InputError, match=str(path)) as info:
        tj.Rover.from_toml(path)
    assert words in str(info.value)
    out = tmp_path / "out"
    capsys.readouterr()
    code = main(["sweep", "--roll", "0", "--rover", str(path), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and str(path) in lines[0], err
    assert not out.exists()


#: Bekker's parameters of two soils from a published table (Wong, J. Y., Theory of Ground
#: Vehicles, 4th ed., Wiley 2008, Table 2.3): (n, kc [kN/m^(n+1)], kφ [kN/m^(n+2)], c [kPa],
#: φ [deg]).
WONG_TABLE = {"dry sand (Land Locomotion Lab.)": (1.1, 0.99, 1528.43, 1.04, 28.0),
              "LETE sand": (0.79, 102.0, 5301.0, 1.3, 31.1)}


@pytest.mark.parametrize("name", sorted(WONG_TABLE))
def test_bekker_parameters_give_bekkers_pressure_and_come_back(name):
    """A soil from a published Bekker table: the wheel's normal stress ahead of θm is Bekker's
    p = (kc/b + kφ)·zⁿ at the plate width b (z the local sinkage), and `to_bekker` returns
    the table's values. Without cohesion the cohesive term is folded into kφ: the pressure is
    still Bekker's at that width."""
    n, kc, kphi, c, phi = WONG_TABLE[name]
    width, rho = 0.1, 1600.0
    wheel = tj.Wheel(radius=0.1, width=width)
    for cohesion in (c * 1e3, 0.0):
        soil = tj.Soil.from_bekker(kc * 1e3, kphi * 1e3, n, width=width, c=cohesion,
                                   phi=math.radians(phi), rho=rho, base=tj.Soil.toyoura())
        assert soil.k == tj.Soil.toyoura().k and float(soil.n) == n
        if cohesion:
            back = soil.to_bekker(width)
            assert back == pytest.approx((kc * 1e3, kphi * 1e3, n), rel=1e-12)
        sinkage = 0.03  # deep enough that the patch is longer than wide: the plate is b
        field = tj.stress_field(soil, wheel, sinkage, 0.0, 0.0, n_theta=201, n_y=3)
        theta = np.asarray(field.theta)
        theta_f = math.acos(1 - sinkage / 0.1)
        theta_m = float(soil.a0) * theta_f
        front = (theta > theta_m + 1e-3) & (theta < theta_f - 1e-3)
        z = 0.1 * (np.cos(theta[front]) - math.cos(theta_f))
        bekker = (kc * 1e3 / width + kphi * 1e3) * z**n
        assert np.asarray(field.sigma)[1, front] == pytest.approx(bekker, rel=1e-9)
    with pytest.raises(ValueError, match="base must be a terrajax.Soil"):
        tj.Soil.from_bekker(1.0, 1.0, 1.0, width=0.1, c=0.0, phi=0.5, rho=1600.0, base=None)
    with pytest.raises(ValueError, match="positive"):
        tj.Soil.from_bekker(1.0, 1.0, 1.0, width=-0.1, c=0.0, phi=0.5, rho=1600.0,
                            base=tj.Soil.toyoura())
