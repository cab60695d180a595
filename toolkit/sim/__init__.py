"""Physically faithful simulator of the Livox Mid-40 + spinning-mirror rig, scenes and references.

API for other simulators (e.g. the robot / mapping dataset):

* ``toolkit.sim.scenes.build_scene(name, seed=0) -> Scene`` — ``"parking"``, ``"npp"``,
  ``"terrain"``: a triangle mesh with per-triangle reflectivity and an Open3D
  ``RaycastingScene``; ``scene.cast(origins, directions) -> (distance, reflectivity, normal,
  label)`` (distance inf where nothing is hit). Extra attributes: ``scene.stations`` (parking), ``scene.path``
  (npp, waypoints of a ≥ 200 m loop), ``scene.features`` (parking planar features A–F).
* ``toolkit.sim.rig.RigConfig`` — truth calibration (mirror plane + axis), RPM + ripple,
  encoder, mirror reflectance, occluded sectors, Livox noise / range limits, clocks, network.
* ``toolkit.sim.rig.scan_rig(scene, rig, t0, t1, pose_fn, seed) -> RigScan`` with
  ``pose_fn(t: (N,) seconds) -> (N,4,4)`` (or one (4,4)) world-from-Livox poses. ``RigScan``
  holds one row per Livox firing slot (100 000/s): ``t`` (true time), ``hit`` mask,
  ``raw`` (N,3) raw Livox point L·b with noise (0 where no return), ``intensity`` (u8),
  ``theta`` (true mirror angle), ``livox_truth`` (N,3) true point in the Livox frame,
  ``world`` (N,3); plus the streams ``encoder`` (``EncoderStream``: time_us, count, flags, seq)
  and ``packets`` (``LivoxPacketStream``: per packet timestamp type / value and the controller
  send time). A long run can be simulated window by window (bounded memory): call
  ``scan_rig`` on consecutive [t0, t1) with ``encoder_margin_s=0`` and a different ``seed`` per
  window; packets and encoder samples then partition exactly (stamps and sequence numbers
  continue across windows). Times are seconds from the capture start; add
  ``rig.clock.controller_start_s`` for the controller clock (time_us / 1e6).
* ``toolkit.sim.capture.write_capture_pcap(path, scan, rig, seed)`` — Livox + encoder UDP
  packets with host arrival times (latency jitter, overtaking, drops, duplicates) into one pcap;
  ``CapturePcapWriter(path, rig)`` (context manager, ``.add(scan, seed)`` per window) streams
  consecutive windows into one pcap in arrival order. ``truth_columns(scan, ...)`` gives the
  truth-table columns; ``write_capture_lvx`` / ``reference_log_columns`` the LVX / CSV forms.
* ``toolkit.sim.vlp16.scan_vlp16(scene, t0, t1, pose_fn, seed, cfg) -> Vlp16Scan``,
  ``vlp16_packets(scan) -> (P, 1206) uint8`` and ``write_vlp16_pcap(path, scan, seed)``.
* ``toolkit.sim.tls.simulate_tls(scene, stations, cfg, voxel_m, seed) -> TlsCloud`` (Z+F-like).
* Datasets: ``capture.simulate_capture``, ``calibration_dataset.simulate_calibration``,
  ``dem.simulate_dem``, ``sample.simulate_sample``; each writes a ``manifest.json``
  (``dataset.write_manifest``).
* ``toolkit.sim.livox.livox_pattern(seconds)`` — bare Livox Risley pattern.

CLI: ``cli/simulate.py`` holds the ``simulate`` group; a module ``cli/simulate_<name>.py``
exposing a click ``command`` is added to the group automatically (``simulate mapping``).
"""


def simulate_sample(out_dir="sample_data", seed: int = 0, progress=None) -> dict:
    """Regenerate the committed sample data set (see `toolkit.sim.sample`)."""
    from toolkit.sim.sample import simulate_sample as _simulate_sample

    return _simulate_sample(out_dir, seed=seed, progress=progress)
