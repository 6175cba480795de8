"""What a site learns of itself from its traffic, kept across restarts in one JSON file.

The file (``wim-estimate --site-state``, the estimator node's ``site_state_file``) holds
the sleepers' stiffnesses learnt from the slow trains (`SiteLearning`: ``drift``,
``rails``) and, weighing bouncing trains (``dynamic_k0``), each instrumented rail's
roughness and what the profile-fitted trains told of its profile (`DynamicLearning`:
``dynamics``, rail -> its record). Without the second a restarted estimator would weigh
its next fast trains as a new site's first ones: the table's larger errors of a fit
without the site's rail (`dynamic_table`'s ``profile_alone``), and larger errors in
fact (the field bench's ``first_trains``). A file without ``dynamics`` (written before
it was kept, or without ``dynamic_k0``) is a site that has learnt no dynamics yet, and
`SiteLearning.load` reads a file with it as the stiffnesses alone.

Example
-------
>>> import tempfile, pathlib
>>> from wim_estimator.dynamic import DynamicLearning
>>> from wim_estimator.sensitivity import SiteLearning
>>> path = pathlib.Path(tempfile.mkdtemp()) / "site.json"
>>> SiteState(SiteLearning(), {"left": DynamicLearning(k0=0.5)}).save(path)
>>> round(SiteState.load(path).dynamics["left"].k, 3)
0.5
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from wim_estimator.dynamic import DynamicLearning
from wim_estimator.rail_profile import ProfileModel
from wim_estimator.sensitivity import SiteLearning, read_json, write_json_atomic
from wim_msgs_py.errors import RecordError


@dataclass
class SiteState:
    """The site's stiffnesses (`SiteLearning`) and, per rail, its dynamics
    (`DynamicLearning`), as one JSON file written atomically."""

    learning: SiteLearning = field(default_factory=SiteLearning)
    dynamics: dict[str, DynamicLearning] = field(default_factory=dict)

    def save(self, path: str | Path) -> None:
        write_json_atomic(path, {**self.learning.to_dict(), "dynamics": {
            rail: d.to_dict() for rail, d in sorted(self.dynamics.items())}})

    @classmethod
    def load(cls, path: str | Path) -> SiteState:
        """The state in ``path``; `RecordError` naming the file and the field that is
        wrong, also a rail's evidence of other harmonics than the product's profile
        fit's (`ProfileModel`: a file of another version of the model)."""
        doc = read_json(path, "a site-state file")
        learning = SiteLearning.from_dict(doc, str(path))
        dynamics = doc.get("dynamics", {})
        if not isinstance(dynamics, dict):
            raise RecordError(f"{path}: dynamics", "must map each rail to its record")
        n_c = 2 * ProfileModel().harmonics().size
        out = {}
        for rail, rec in dynamics.items():
            d = DynamicLearning.from_dict(rec, f"{path}: dynamics.{rail}")
            if d.rail is not None and d.rail.shift.size != n_c:
                raise RecordError(f"{path}: dynamics.{rail}.rail.shift", (
                    f"evidence of {d.rail.shift.size} harmonic coefficients, the profile "
                    f"fit has {n_c}"))
            out[str(rail)] = d
        return cls(learning, out)
