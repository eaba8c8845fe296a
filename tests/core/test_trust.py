"""metrics.json's ``trust`` (core/metrics.py trust): each check flags its case and only it."""

from scanlab.core.metrics import trust


def test_a_sound_result_is_trusted():
    good = {"cameras": {"frames_placed": 24, "reprojection_rms_px": 0.38,
                        "rotation_error_deg_mean": 0.23,
                        "center_error_mean_frac_diameter": 0.0015},
            "surface": {"completeness": 0.9}, "coverage_predicted": {"share": 0.95},
            "depth": {"coverage": 0.97}}
    assert trust(good, frames=24) == {"trustworthy": True, "reasons": []}
    assert trust({}) == {"trustworthy": True, "reasons": []}


def test_each_failure_is_named():
    """The issue's orbit case: every frame placed, yet 20 deg mean rotation error and centres
    11 % of the orbit off; and the other checks one at a time."""
    orbit = {"cameras": {"frames_placed": 60, "reprojection_rms_px": 0.6,
                         "rotation_error_deg_mean": 20.0,
                         "center_error_mean_frac_diameter": 0.11}}
    t = trust(orbit, frames=60)
    assert not t["trustworthy"]
    assert t["reasons"] == ["poses off the ground truth: 20 deg mean rotation error, centres "
                            "11 % of the orbit off"]
    # the knot on the default orbit as measured (tests pass it as data: 155.6 deg, 26.5 %)
    t = trust({"cameras": {"frames_placed": 60, "reprojection_rms_px": 0.60,
                           "rotation_error_deg_mean": 155.59,
                           "center_error_mean_frac_diameter": 0.265}}, frames=60)
    assert t["reasons"] == ["poses off the ground truth: 156 deg mean rotation error, centres "
                            "26.5 % of the orbit off"]
    t = trust({"cameras": {"frames_placed": 8, "reprojection_rms_px": 2.5}}, frames=24)
    assert t["reasons"] == ["16 of 24 frames not placed",
                            "reprojection RMS 2.5 px: the poses do not fit the tracks"]
    t = trust({"depth": {"coverage": 0.3}})
    assert t["reasons"] == ["only 30 % of the object's pixels have a depth"]
    t = trust({"surface": {"completeness": 0.4}, "coverage_predicted": {"share": 0.9}})
    assert t["reasons"] == ["completeness 40 % against the 90 % the rig lets the method see"]
    # the faint pebble with ssd at the defaults, as measured: 10.78 % of the diagonal
    t = trust({"surface": {"accuracy_rel": 0.1078, "completeness": 0.175},
               "coverage_predicted": {"share": 0.253}})
    assert t["reasons"] == ["90 % of the points only within 10.8 % of the diagonal of the "
                            "true surface"]
    # sparse structure-from-motion points are not held to a completeness
    assert trust({"cameras": {"frames_placed": 5}, "surface": {"completeness": 0.01},
                  "coverage_predicted": {"share": 0.9}}, frames=5)["trustworthy"]
    # within the gap: a method below its coverage by less than 30 points is not flagged
    assert trust({"surface": {"completeness": 0.7},
                  "coverage_predicted": {"share": 0.9}})["trustworthy"]
