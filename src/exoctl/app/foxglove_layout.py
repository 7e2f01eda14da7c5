"""The Foxglove layout of a session (docs/foxglove-layout.json for one leg): the gait q_d,
the reshaped reference q_r and the measured q per joint, the torque estimate τ̂ beside the
torque sent, the leg in 3D from /robot_description moved by /tf, and the events. Built
with foxglove-sdk's layout types, so it is the layout Foxglove's importer takes."""

from __future__ import annotations

from collections.abc import Sequence

from exoctl.core.feeds import topic

COLOURS = {"q_d_rad": "#9e9e9e", "q_r_rad": "#1f77b4", "q_rad": "#d62728", "tau_ext_hat_nm": "#2ca02c"}


def layout_json(joints: Sequence[str]) -> str:
    """The layout, as Foxglove imports it (Layouts → Import from file)."""
    import foxglove.layouts as fl

    def series(field: str, j: int, name: str, label: str) -> fl.PlotSeries:
        return fl.PlotSeries(
            value=f"{topic('telemetry')}.{field}[{j}]", label=f"{label} {name}", color=COLOURS.get(field), enabled=True
        )

    def angle_plot(j: int, name: str) -> fl.PlotPanel:
        paths = [series("q_d_rad", j, name, "q_d"), series("q_r_rad", j, name, "q_r"), series("q_rad", j, name, "q")]
        return fl.PlotPanel(title=f"{name}: angles (rad)", config=fl.PlotConfig(paths=paths, show_legend=True))

    def torque_plot(j: int, name: str) -> fl.PlotPanel:
        paths = [series("tau_ext_hat_nm", j, name, "τ̂"), series("tau_sent_nm", j, name, "τ sent")]
        return fl.PlotPanel(title=f"{name}: torques (N·m)", config=fl.PlotConfig(paths=paths, show_legend=True))

    plots = [
        fl.SplitItem(
            content=fl.SplitContainer(
                direction="column",
                items=[fl.SplitItem(content=angle_plot(j, n)), fl.SplitItem(content=torque_plot(j, n))],
            )
        )
        for j, n in enumerate(joints)
    ]
    three_d = fl.ThreeDeePanel(
        title="the leg",
        config=fl.ThreeDeeConfig(
            follow_tf="pelvis",
            layers={
                "grid": fl.BaseRendererGridLayerSettings(),
                "urdf": fl.BaseRendererUrdfLayerSettings(
                    label="exoctl robot",
                    source_type="topic",
                    topic=topic("robot_description"),
                    control_mode="transforms",
                    display_mode="visual",
                ),
            },
        ),
    )
    events = fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render=topic("events")))
    side = fl.SplitContainer(
        direction="column", items=[fl.SplitItem(proportion=2, content=three_d), fl.SplitItem(content=events)]
    )
    content = fl.SplitContainer(
        direction="row",
        items=[
            fl.SplitItem(proportion=len(joints), content=fl.SplitContainer(direction="row", items=plots)),
            fl.SplitItem(proportion=1.5, content=side),
        ],
    )
    return fl.Layout(content=content).to_json()
