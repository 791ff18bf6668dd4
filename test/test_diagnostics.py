"""The node's /diagnostics status and the input monitor's reports, without DDS."""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticStatus

from rtm3d_ros.diagnostics import FrameStats, diagnostic_status
from rtm3d_ros.input_monitor import InputIssue, InputMonitor


# ----------------------------------------------------------------------------- diagnostics
def test_diagnostic_status_levels():
    stats = FrameStats()
    t0 = stats.snapshot()
    s = diagnostic_status(stats.snapshot(), t0, "/ns/rtm3d: detector", "cpu")
    assert s.level == DiagnosticStatus.WARN and s.message == "no images received"
    # an inactive managed node receives nothing by its manager's choice: OK, and it says why
    s = diagnostic_status(stats.snapshot(), t0, "/ns/rtm3d: detector", "cpu", inactive=True)
    assert s.level == DiagnosticStatus.OK and s.message.startswith("inactive")
    assert s.name == "/ns/rtm3d: detector" and s.hardware_id == "cpu"
    stats.count("received", 3)
    stats.count("skipped_no_camera_info", 3)
    t1 = stats.snapshot()
    assert diagnostic_status(t1, t0, "n", "cpu").message == "waiting for CameraInfo"
    stats.count("received", 10)
    stats.count("processed", 8)
    stats.count("dropped", 2)
    for _ in range(8):
        stats.frame_done(120.0, 100.0, 150.0)
    t2 = stats.snapshot()
    s = diagnostic_status(t2, t1, "n", "cpu")
    assert s.level == DiagnosticStatus.OK
    values = {kv.key: kv.value for kv in s.values}
    assert values["frames processed"] == "8" and values["frames dropped"] == "2"
    assert values["latency (ms, median)"] == "120.0" and values["frames skipped (no CameraInfo)"] == "3"
    assert float(values["processing rate (Hz)"]) > 0
    stats.count("received", 2)
    stats.error("rejected", "bad encoding")
    stats.error("rejected", "bad encoding")
    s = diagnostic_status(stats.snapshot(), t2, "n", "cpu")
    assert s.level == DiagnosticStatus.ERROR and "bad encoding" in s.message
    assert {kv.key: kv.value for kv in s.values}["last error"] == "bad encoding"



def test_diagnostics_report_the_ground_estimate_and_the_far_field_pass():
    stats = FrameStats()
    t0 = stats.snapshot()
    for height, far in ((1.62, True), (1.66, False), (None, True), (1.70, False), (float("nan"), False)):
        stats.frame_estimates(height, far)
    values = {kv.key: kv.value for kv in diagnostic_status(stats.snapshot(), t0, "n", "cpu").values}
    assert values["ground height below camera (m, median)"] == "1.660"  # no estimate / NaN frames left out
    assert values["frames with the far-field pass"] == "2"
    assert {kv.key: kv.value for kv in diagnostic_status(t0, None, "n", "cpu").values}[
        "ground height below camera (m, median)"] == "n/a"


# ----------------------------------------------------------------------------- input monitor
TOPIC = "/camera/image_raw"


def test_input_monitor_starved_only_with_matched_publishers_and_warns_once():
    m = InputMonitor(TOPIC, starved_after_s=5.0, repeat_s=30.0)
    assert m.check(0.0, 0).ok and m.check(10.0, 0).ok  # no publisher: plain "no images", not starvation
    assert m.check(11.0, 1).ok  # matched now: the clock starts here
    assert m.check(15.9, 1).ok
    h = m.check(16.0, 1, image_size=(1242, 375))
    assert [p.issue for p in h.problems] == [InputIssue.STARVED] and h.to_log == h.problems
    msg = h.problems[0].message
    assert "no image for 5 s on /camera/image_raw although 1 publisher is matched" in msg
    assert "1242x375" in msg and "1.4 MB" in msg and "default transports" in msg
    assert "fastdds_large_images.xml" in msg and "FASTDDS_DEFAULT_PROFILES_FILE" in msg
    assert f"qos_overrides.{TOPIC}.subscription.reliability:=reliable" in msg and "\n" not in msg
    values = dict(h.values)
    assert values["image publishers matched"] == "1" and values["seconds since last image"] == "never"
    # one warning, not one per diagnostics tick; repeated while it lasts
    assert all(not m.check(t, 1).to_log for t in (17.0, 30.0, 45.9))
    assert m.check(46.0, 1).to_log
    # images arrive: resolved; they stop again: a new onset, logged at once
    m.on_image(50.0)
    assert m.check(50.5, 1).ok and m.check(54.9, 1).ok
    h = m.check(55.0, 1)
    assert h.to_log and "no image since the last one for 5 s" in h.problems[0].message
    # the publisher goes away: not starvation (the node's "no images received" covers it)
    assert m.check(56.0, 0).ok


def test_input_monitor_lost_samples_and_incompatible_qos():
    m = InputMonitor(TOPIC, lost_window_s=10.0)
    m.check(0.0, 1)
    m.on_image(0.5)
    m.on_message_lost(2, 1.0)
    h = m.check(1.2, 1, image_size=(1242, 375))
    assert [p.issue for p in h.problems] == [InputIssue.LOST] and h.to_log
    assert "DDS lost 2 image(s) on /camera/image_raw" in h.problems[0].message
    assert dict(h.values)["images lost in transport (DDS)"] == "2"
    m.on_image(1.5)
    assert m.check(10.9, 0).problems and m.check(11.1, 0).ok  # the report fades after the window
    m.on_incompatible_qos(1, "RELIABILITY", 12.0)
    h = m.check(12.5, 0)  # an incompatible publisher is not matched
    assert [p.issue for p in h.problems] == [InputIssue.INCOMPATIBLE_QOS] and h.to_log
    msg = h.problems[0].message
    assert "incompatible" in msg and "RELIABILITY" in msg and "subscription.reliability:=best_effort" in msg
    m.on_image(13.0)  # images from another, compatible publisher: no longer starving us
    assert m.check(13.5, 1).ok


def test_diagnostic_status_names_the_input_problem():
    stats = FrameStats()
    t0 = stats.snapshot()
    m = InputMonitor(TOPIC, starved_after_s=5.0)
    m.check(0.0, 1)
    health = m.check(6.0, 1, image_size=(1242, 375))
    s = diagnostic_status(stats.snapshot(), t0, "n", "cpu", input_health=health)
    assert s.level == DiagnosticStatus.WARN and s.message == health.problems[0].message
    values = {kv.key: kv.value for kv in s.values}
    assert values["image publishers matched"] == "1" and "fastdds_large_images.xml" in values["input problem: starved"]
    # the bare message stays for "nobody publishes"; an ERROR is not downgraded by an input problem
    assert diagnostic_status(stats.snapshot(), t0, "n", "cpu",
                             input_health=InputMonitor(TOPIC).check(0.0, 0)).message == "no images received"
    t1 = stats.snapshot()
    stats.count("received", 2)
    stats.error("rejected", "bad encoding")
    assert diagnostic_status(stats.snapshot(), t1, "n", "cpu", input_health=health).level == DiagnosticStatus.ERROR


def test_a_synthetic_only_model_is_named_in_every_status():
    from rtm3d_core.inference.pipeline import synthetic_only_warning

    assert synthetic_only_warning("m.pt", "kitti") is None and synthetic_only_warning("m.pt", "unknown") is None
    warning = synthetic_only_warning("models/rtm3d_demo.pt", "synthetic")
    assert "synthetic scenes only" in warning and "Real weights" in warning
    stats = FrameStats()
    t0 = stats.snapshot()
    values = {kv.key: kv.value for kv in diagnostic_status(stats.snapshot(), t0, "n", "cpu",
                                                           model_warning=warning).values}
    assert values["model warning"] == warning
    assert "model warning" not in {kv.key for kv in diagnostic_status(stats.snapshot(), t0, "n", "cpu").values}
