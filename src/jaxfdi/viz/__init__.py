"""Every matplotlib figure of jaxfdi (imported only by the command line and the experiments)."""

from jaxfdi.viz.compare import comparison_figure
from jaxfdi.viz.demo import plot_cases, plot_delay_histograms, plot_tip_paths
from jaxfdi.viz.figures import JOINT_COLOURS, new_figure, save_figure
from jaxfdi.viz.replay import replay_figure
from jaxfdi.viz.sensitivity import plot_signature, signature_figure
from jaxfdi.viz.sweep import YLABELS, plot_reach_map, plot_sweep, plot_zone_areas, sweep_figures
from jaxfdi.viz.zones import plot_zone
