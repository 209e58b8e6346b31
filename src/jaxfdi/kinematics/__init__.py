"""Exact kinematics of the arm with blocked joints: fault zones and their border arcs, reachability, the nearest reachable point, the optax route for other criteria, zone areas, the paper's stored zone table."""

from jaxfdi.kinematics.areas import grid_area, zone_areas
from jaxfdi.kinematics.geometry import MAX_JOINTS, TWO_PI, NearestResult, group_chain, joint_groups, safe_abs, safe_arg, tip_point, tolerances
from jaxfdi.kinematics.optimal import distance_criterion, motion_criterion, optimal_reachable
from jaxfdi.kinematics.reach import is_reachable, nearest_chunked, nearest_reachable, prepare_query, reachable_chunked
from jaxfdi.kinematics.solver import nearest_one
from jaxfdi.kinematics.table import ZoneTable, build_zone_table, check_zone_table, table_nearest, workspace_box
from jaxfdi.kinematics.zones import STATUS_NAMES, ZoneArcs, border_arc_indices, border_samples, describe_arc, zone_arcs
