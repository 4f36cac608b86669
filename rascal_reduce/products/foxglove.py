"""The Foxglove side of the MCAP export: its topic names and the layout written beside it.

``rascal-reduce export --format mcap`` writes ``<name>.mcap`` and ``<name>.layout.json``
(``docs/export.md`` §"Foxglove layout"). The topic names below are the only place they are
spelled: the MCAP writer (``products/export.py``) registers its channels under them, and
:func:`foxglove_layout` builds its panels from the channels the writer registered, so the
layout cannot name a topic or a field that the export lacks.

The layout is Foxglove's layout JSON (what *Layouts → Import from file* reads): a
``configById`` map of panel id (``<PanelType>!<id>``) to panel configuration, a ``layout``
tree of the react-mosaic splits (``first``, ``second``, ``direction``,
``splitPercentage``), and empty ``globalVariables`` and ``userNodes``. The panels are
*Plot* (``paths``: message paths ``/topic.field``, plotted against the message log time)
and *State Transitions* (the same paths, for discrete values such as strings).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

#: the block topics: full rate, rad (ICD section 3 layout)
TPP_BLOCK_TOPIC = "/reduced/tpp"
#: the plot topics: one sample per message, degrees, decimated
TPP_PLOT_TOPIC = "/plot/tpp"
#: the panel configuration key of a panel's title
PANEL_TITLE_KEY = "foxglovePanelTitle"
#: Greek letters of the plotted angles, for the series labels
_SYMBOL = {"beta": "β", "zeta": "ζ", "theta": "θ"}


def blade_block_topic(k: int) -> str:
    """Blade ``k``'s block topic (``blades.parquet`` columns, full rate, rad)."""
    return f"/reduced/blade/{k}"


def blade_plot_topic(k: int) -> str:
    """Blade ``k``'s plot topic (β, ζ, θ in degrees, decimated)."""
    return f"/plot/blade/{k}"


def health_topic(k: int) -> str:
    """Blade ``k``'s health topic (``health.parquet``: one message at each change)."""
    return f"/health/blade/{k}"


# --------------------------------------------------------------------------- panels


def _series(channels: Mapping[str, Sequence[str]], topic: str, field: str,
            label: str) -> list[dict[str, Any]]:
    """The one series ``topic.field``, or none when the export has no such field."""
    if field not in channels.get(topic, ()):
        return []
    return [{"value": f"{topic}.{field}", "label": label, "enabled": True,
             "timestampMethod": "receiveTime"}]


def _plot(title: str, paths: list[dict[str, Any]]) -> dict[str, Any]:
    """A Plot panel of time histories (x: the message log time, synced with the others)."""
    return {PANEL_TITLE_KEY: title, "paths": paths, "showLegend": True,
            "legendDisplay": "top", "showPlotValuesInLegend": True, "showXAxisLabels": True,
            "showYAxisLabels": True, "isSynced": True, "xAxisVal": "timestamp",
            "sidebarDimension": 240}


def _state_transitions(title: str, paths: list[dict[str, Any]]) -> dict[str, Any]:
    """A State Transitions panel: one row per path, coloured by its value."""
    return {PANEL_TITLE_KEY: title, "isSynced": True,
            "paths": [{k: v for k, v in p.items() if k != "enabled"} for p in paths]}


def _stack(ids: Sequence[Any], direction: str, weights: Sequence[float]) -> Any:
    """A mosaic node splitting ``ids`` along ``direction`` (``row``: side by side,
    ``column``: one above the other), each taking its share of ``weights``."""
    if len(ids) == 1:
        return ids[0]
    return {"first": ids[0], "second": _stack(ids[1:], direction, weights[1:]),
            "direction": direction,
            "splitPercentage": round(100.0 * weights[0] / sum(weights), 3)}


def _blade_panels(channels: Mapping[str, Sequence[str]], blades: Sequence[int],
                  figure_blade: int, estimate: str) -> dict[str, dict[str, Any]]:
    """Figure 4 of ``figure_blade``, and β, ζ, θ of every blade (one Plot each)."""
    top = blade_plot_topic(figure_blade)
    if "laser_beta_deg" in channels.get(top, ()):
        # the seed paper's figure 4: the laser-measured flap against the estimate's
        fig4 = (_series(channels, top, "laser_beta_deg", "β, lasers")
                + _series(channels, top, "beta_deg", f"β, {estimate}"))
        title = f"Figure 4, blade {figure_blade}: laser measured and {estimate} flap β, deg"
    else:  # a folder written before the laser columns: the estimates and the lasers' θ
        fig4 = (_series(channels, top, "beta_deg", f"β, {estimate}")
                + _series(channels, top, "zeta_deg", f"ζ, {estimate}")
                + _series(channels, top, "theta_deg", "θ, lasers"))
        title = f"Figure 4, blade {figure_blade}: lasers (θ) and {estimate} (β, ζ), deg"
    panels = {"Plot!figure4": _plot(title, fig4)}
    for angle, word in (("beta", "Flap"), ("zeta", "Lag"), ("theta", "Feathering")):
        sym = _SYMBOL[angle]
        paths = [s for k in blades for s in _series(channels, blade_plot_topic(k),
                                                    f"{angle}_deg", f"{sym}{k}")]
        panels[f"Plot!{angle}"] = _plot(f"{word} {sym}, all blades, deg", paths)
    # the estimates' 1-σ (outputs.md): flat while every sensor works, a step where a
    # blade's lasers are lost
    panels["Plot!sigma"] = _plot("1-σ of β, ζ, θ, all blades, deg", [
        s for angle in ("beta", "zeta", "theta") for k in blades
        for s in _series(channels, blade_plot_topic(k), f"{angle}_sigma_deg",
                         f"σ {_SYMBOL[angle]}{k}")])
    return panels


def _rotor_panels(channels: Mapping[str, Sequence[str]], blades: Sequence[int]
                  ) -> dict[str, dict[str, Any]]:
    """The tip-path plane (flap and lag multi-blade coordinates) and the health."""
    panels = {}
    for axis, what in (("beta", "Tip-path plane: flap"),
                       ("zeta", "Lag multi-blade coordinates")):
        sym = _SYMBOL[axis]
        panels[f"Plot!tpp_{axis}"] = _plot(f"{what} {sym}_0, {sym}_1c, {sym}_1s, {sym}_d, deg", [
            s for c in ("0", "1c", "1s", "d")
            for s in _series(channels, TPP_PLOT_TOPIC, f"{axis}_{c}_deg", f"{sym}_{c}")])
    health = [s for k in blades for field, label in
              (("laser", "lasers"), ("accel", "accelerometers"), ("theta_source", "θ from"))
              for s in _series(channels, health_topic(k), field, f"blade {k} {label}")]
    health += _series(channels, TPP_PLOT_TOPIC, "blades_used", "TPP blades used (bitmask)")
    panels["StateTransitions!health"] = _state_transitions(
        "Health: lasers, accelerometers, θ source per blade; blades in the TPP fit", health)
    return panels


def foxglove_layout(channels: Mapping[str, Sequence[str]], blades: Sequence[int],
                    figure_blade: int, estimate: str = "smoother") -> dict[str, Any]:
    """The Foxglove layout of an MCAP export (``docs/export.md`` §"Foxglove layout").

    Panels: *Figure 4* (one blade's laser-measured flap against the estimator's; in a
    folder without the laser columns, its β, ζ from the estimator and θ from the lasers),
    the flap, lag and feathering of all blades, the tip-path plane (flap) and the lag
    multi-blade coordinates, the estimates' 1-σ, and the health (a State Transitions
    panel). A series whose
    field is not in ``channels`` is left out, and a panel left with none is dropped, so
    that every message path of the layout exists in the export.

    Parameters
    ----------
    channels : mapping of str to sequence of str
        Every topic of the export and its message fields (the JSON keys of its schema).
    blades : sequence of int
        The blade numbers, in the order of the series.
    figure_blade : int
        The blade of the figure-4 panel.
    estimate : str
        What the β, ζ series are: ``"smoother"`` (offline) or ``"causal filter"``.

    Returns
    -------
    dict
        The layout JSON: ``configById``, ``layout``, ``globalVariables``, ``userNodes``,
        ``playbackConfig``.
    """
    panels = {**_blade_panels(channels, blades, figure_blade, estimate),
              **_rotor_panels(channels, blades)}
    panels = {pid: cfg for pid, cfg in panels.items() if cfg["paths"]}
    # left: figure 4 above the three angles; right: the TPP, the lag MBC, the σ, the
    # health
    columns = []
    for placed in ((("Plot!figure4", 2.0), ("Plot!beta", 1.0), ("Plot!zeta", 1.0),
                    ("Plot!theta", 1.0)),
                   (("Plot!tpp_beta", 1.0), ("Plot!tpp_zeta", 1.0), ("Plot!sigma", 1.0),
                    ("StateTransitions!health", 1.5))):
        here = [(pid, w) for pid, w in placed if pid in panels]
        if here:
            columns.append(_stack([p for p, _ in here], "column", [w for _, w in here]))
    return {"configById": panels,
            "layout": _stack(columns, "row", [55.0, 45.0]) if columns else None,
            "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1.0}}
