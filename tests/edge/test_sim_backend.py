"""edge-run finds its simulator by name: the MuJoCo backend is registered, an unknown one is refused by name."""

import pytest

from edge.runtime.sim_backend import BackendError, load_backend


def test_the_mujoco_backend_is_found_by_its_entry_point():
    backend = load_backend("mujoco")
    assert backend.name == "mujoco"
    assert backend.load_scenario("students03_00").scene == "students03"


def test_an_unknown_backend_names_what_is_installed_and_what_to_do():
    with pytest.raises(BackendError, match=r"no simulator backend 'gazebo'.*installed: mujoco.*sgnav\[sim\]"):
        load_backend("gazebo")
