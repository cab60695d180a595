"""Capture health (paper §4, Fig. 7): what arrived, what was repaired, how well the clocks fit.

``build_health(synchronizer) -> dict`` (JSON-ready) with sections ``livox``, ``encoder``,
``pps``, ``rotation_rpm``, ``time_fit``, ``methods`` (where the paper's helper register and the
robust estimator disagree) and ``fig7`` (arrival-order series behind a Fig. 7-like timing
diagram: host time, Livox fraction, helper register, robust whole second; encoder host time,
controller time and PPS line). ``health_rows(health) -> list[(key, value)]`` is the terminal table.
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)


def build_health(sync) -> dict:
    """Summarise a ``toolkit.sync.pipeline.Synchronizer`` after (or during) a run."""
    c = sync.c
    st = sync.track.stats
    rates = np.array(sync.rate.history) if sync.rate is not None and sync.rate.history else np.zeros(0)
    ppm = (rates - 1.0) * 1e6
    delivered = c["points_delivered"]
    kept = c["points_written"] - (c["points_empty"] if sync.cfg.keep_empty else 0)
    from toolkit.sync.flags import FLAG_NAMES

    rpm = sync.track.rpm_summary()
    warnings = []
    fastest = max(abs(rpm["min"]), abs(rpm["max"])) if rpm["max"] is not None else None
    if fastest is not None and fastest > sync.cfg.max_rpm:
        # the count is unwrapped per sample: above ±counts_per_rev/2 per sample the speed aliases
        alias = 60.0 * sync.cfg.encoder_rate_hz / 2
        warnings.append(f"implausible mirror speed {fastest:.0f} RPM (limit {sync.cfg.max_rpm:.0f}): the encoder "
                        f"count aliases beyond {alias:.0f} RPM at {sync.cfg.encoder_rate_hz:g} Hz, so the angles "
                        f"may be wrong")
        log.warning("%s", warnings[-1])
    if st.out_of_range:
        warnings.append(f"{st.out_of_range} encoder packets with a count outside [0, {sync.cfg.counts_per_rev}) "
                        f"rejected")
    return {
        "warnings": warnings,
        "method": sync.cfg.method,
        "flags": {str(bit): name for bit, name in FLAG_NAMES.items()},
        "livox": {
            "packets": c["livox_packets"], "foreign_datagrams": c["livox_foreign"],
            "duplicates": c["livox_duplicates"], "reorders": c["livox_reorders"], "drops": c["livox_drops"],
            "late": c["livox_late"], "unresolved": c["unresolved_packets"],
            "prelock_packets": c["prelock_packets"], "prelock_excluded": c["prelock_excluded"],
            "prelock_fit": c["prelock_fit"],
            "points_delivered": delivered, "points_empty": c["points_empty"], "points_written": c["points_written"],
            "points_lost": c["points_lost"], "repeated_stamps": c["livox_repeated_stamps"],
            # of the points with a return that reached the host, the share written (packets left out
            # as unresolved or pre-lock count; network duplicates of written packets do not)
            "points_kept_fraction": (kept / (delivered + c["points_lost"])) if delivered + c["points_lost"] else None,
            "points_no_angle": c["points_no_angle"], "points_unhomed": c["points_unhomed"],
            "points_nominal_rate": c["points_nominal_rate"],
            "clock_drift_ppm": {"median": float(np.median(ppm)) if ppm.size else None,
                                "min": float(ppm.min()) if ppm.size else None,
                                "max": float(ppm.max()) if ppm.size else None, "seconds_measured": int(ppm.size),
                                "rejected": sync.rate.rejected if sync.rate is not None else 0},
        },
        "encoder": {
            "packets": st.received, "malformed": st.malformed, "out_of_range": st.out_of_range,
            "wild_time": st.wild_time, "duplicates": st.duplicates,
            "reorders": st.reorders, "drops": st.drops, "seq_anomalies": st.seq_anomalies, "gaps": st.gaps,
            "longest_gap_ms": st.longest_gap_s * 1e3, "unhomed_samples": st.unhomed,
        },
        "pps": {"livox_wraps": c["wraps"], "missed_pps": c["missed_pps"], "encoder": sync.track.pps_summary(),
                "helper_loads": sync.helper.loads, "helper_corrections": sync.helper.corrections},
        "rotation_rpm": rpm,
        "host_clock": sync.hostclock.summary(),
        "time_fit": {"residual_ms": sync.resid.summary(1e3),
                     "transit_lag_ms": None if sync.lag is None else sync.lag * 1e3},
        "methods": {"selected": sync.cfg.method, "disagreeing_packets": c["disagree_packets"],
                    "disagreement_ranges_s": sync.disagree_ranges},
        "fig7": {"livox": sync.series["livox"], "encoder": sync.series["encoder"],
                 "rpm": [list(x) for x in sync.track.stats.rpm[:2000]]},
    }


def health_rows(h: dict) -> list[tuple[str, object]]:
    """Key/value rows of the terminal summary."""
    lv, en, pps, tf = h["livox"], h["encoder"], h["pps"], h["time_fit"]["residual_ms"]
    rpm = h["rotation_rpm"]
    drift = lv["clock_drift_ppm"]

    def f(v, fmt="{:.4g}"):
        return "n/a" if v is None else fmt.format(v)

    return [
        ("livox packets", lv["packets"]),
        ("  drops / duplicates / reorders / late", f"{lv['drops']} / {lv['duplicates']} / {lv['reorders']} / "
                                                  f"{lv['late']}"),
        ("  pre-lock packets (excluded / fit)", f"{lv['prelock_packets']} ({lv['prelock_excluded']} / "
                                                f"{lv['prelock_fit']})"),
        ("  points delivered / written", f"{lv['points_delivered']} / {lv['points_written']}"),
        ("  points without angle", lv["points_no_angle"]),
        ("  Livox clock drift ppm (median)", f(drift["median"])),
        ("encoder packets", en["packets"]),
        ("  drops / duplicates / reorders", f"{en['drops']} / {en['duplicates']} / {en['reorders']}"),
        ("  gaps > max / longest ms", f"{en['gaps']} / {en['longest_gap_ms']:.3g}"),
        ("PPS wraps / missed", f"{pps['livox_wraps']} / {pps['missed_pps']}"),
        ("  encoder PPS edges / gaps", f"{pps['encoder']['edges']} / {pps['encoder']['gaps']}"),
        ("rotation RPM mean / std", f"{f(rpm['mean'])} / {f(rpm['std'])}"),
        ("time-fit residual ms rms / p99", f"{f(tf['rms'])} / {f(tf['p99'])}"),
        ("helper vs robust disagreeing packets", h["methods"]["disagreeing_packets"]),
        ("host-clock steps (packets re-anchored)",
         f"{h['host_clock']['steps']} ({sum(h['host_clock']['reanchored_packets'].values())})"),
        *(("warning", w) for w in h.get("warnings", [])),
    ]
