"""PNG plots of a benchmark (matplotlib, Agg backend), from the job results alone.

- ``line_delay_convergence.png`` (Figures 5-6 style): Ctrl-VIO's line delay over time from each
  initial value of the line-delay study; the truth dashed; top the whole run, bottom zoomed on
  +-5 us around the truth.
- ``line_delay_sequences.png`` (Figure 4 style): the line delay over time on every sequence of
  the main study (Ctrl-VIO, run 0, started from 0).
- ``trajectories.png`` (Figure 3 style): top view (x, y) of the aligned Ctrl-VIO and GS keyframe
  positions against the ground truth, one panel per sequence (run 0).
"""

from __future__ import annotations

from pathlib import Path


def _plt():
    try:
        import matplotlib
    except ImportError as err:
        from gtsam_rsvio.errors import ConfigError

        raise ConfigError("plots need matplotlib (pip install 'gtsam-rsvio[plots]'), or pass --no-plots") from err
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _truth(rs):
    return next((r.get("line_delay_true_us") for r in rs if r.get("line_delay_true_us") is not None), None)


def plot_convergence(results, path) -> Path | None:
    rs = [r for r in results if r["job"].get("study") == "line-delay" and r["ok"] and r.get("line_delay_us")]
    if not rs:
        return None
    plt = _plt()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    truth = _truth(rs)
    cmap = plt.get_cmap("viridis")
    for k, r in enumerate(sorted(rs, key=lambda r: r["job"]["line_delay_init_s"])):
        c = cmap(k / max(1, len(rs) - 1))
        lab = f"{r['job']['line_delay_init_s'] * 1e6:g} us"
        for ax in (top, bottom):
            ax.plot(r["line_delay_t_s"], r["line_delay_us"], color=c, lw=1.0, label=lab)
    for ax in (top, bottom):
        if truth is not None:
            ax.axhline(truth, color="k", ls="--", lw=1.0, label="truth" if ax is top else None)
        ax.set_ylabel("line delay (us)")
        ax.grid(alpha=0.3)
    if truth is not None:
        bottom.set_ylim(truth - 5, truth + 5)
    bottom.set_xlabel("time (s)")
    top.set_title(f"Ctrl-VIO line delay from several initial values, {rs[0]['job']['sequence']['name']}")
    top.legend(ncol=4, fontsize=7)
    bottom.set_title("zoom: truth ± 5 us", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_sequences_line_delay(results, path) -> Path | None:
    rs = [r for r in results if r["job"].get("study", "main") == "main" and r["job"]["method"] == "ctrl-vio"
          and r["job"]["run"] == 0 and r["ok"] and r.get("line_delay_us")]
    if not rs:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    for r in rs:
        ax.plot(r["line_delay_t_s"], r["line_delay_us"], lw=1.0, label=r["job"]["sequence"]["name"])
    truth = _truth(rs)
    if truth is not None:
        ax.axhline(truth, color="k", ls="--", lw=1.0, label="truth")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("line delay (us)")
    ax.set_title("Ctrl-VIO line delay per sequence (run 0, started from 0)")
    ax.grid(alpha=0.3)
    ax.legend(ncol=4, fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_trajectories(results, path, methods=("ctrl-vio", "gs")) -> Path | None:
    main = [r for r in results if r["job"].get("study", "main") == "main" and r["job"]["run"] == 0]
    names = []
    for r in main:
        n = r["job"]["sequence"]["name"]
        if n not in names:
            names.append(n)
    if not names:
        return None
    plt = _plt()
    ncol = min(3, len(names))
    nrow = -(-len(names) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 4 * nrow), squeeze=False)
    styles = {"ctrl-vio": ("tab:blue", "Ctrl-VIO"), "gs": ("tab:red", "GS"),
              "rs-constvel": ("tab:orange", "RS const-vel"), "ctrl-vio-margimu": ("tab:green", "Ctrl-VIO-margIMU")}
    for ax, name in zip(axes.flat, names):
        rs = [r for r in main if r["job"]["sequence"]["name"] == name and r["ok"]]
        gt = next((r["traj_gt_xyz"] for r in rs if r.get("traj_gt_xyz")), None)
        if gt:
            ax.plot([p[0] for p in gt], [p[1] for p in gt], color="k", ls="--", lw=1.0, label="truth")
        for m in methods:
            r = next((r for r in rs if r["job"]["method"] == m), None)
            if r is None:
                continue
            c, lab = styles[m]
            e = r["traj_est_xyz"]
            ax.plot([p[0] for p in e], [p[1] for p in e], color=c, lw=1.0,
                    label=f"{lab} ({r['ape']['rmse_m'] * 100:.1f} cm)")
        ax.set_title(name)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.suptitle("Estimated (aligned keyframes) vs true trajectories, top view, run 0", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def write_plots(results, out_dir) -> list[Path]:
    out = Path(out_dir)
    made = [plot_convergence(results, out / "line_delay_convergence.png"),
            plot_sequences_line_delay(results, out / "line_delay_sequences.png"),
            plot_trajectories(results, out / "trajectories.png")]
    return [p for p in made if p is not None]
