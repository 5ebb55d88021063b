"""PointNav: a CARLA-style procedural town with robot-centred FPV and BEV renderers.

:func:`make_town` generates a seeded town (road tiles of six layout classes, sidewalks,
buildings, props, weather); :func:`render_bev` and :func:`render_fpv` render it around a pose
(:func:`render_fpv_reference` is the per-pixel parity reference). :class:`DiffDrive` is the
differential-drive robot; :func:`drive` follows expert waypoint routes, :func:`replay` plays
random trajectories (:func:`random_actions`), with camera frames at 15 Hz over 50 Hz control.
:func:`record_fpv_bev` records them as a frame dataset (``navlab-data data=fpv_bev``);
:func:`astar` plans over an occupancy grid such as a BEV (:func:`bev_goal_cell`,
:func:`path_heading`).
"""

from navlab.envs.pointnav.dataset import record_fpv_bev
from navlab.envs.pointnav.planner import astar, bev_goal_cell, path_heading
from navlab.envs.pointnav.render import render_bev, render_fpv, render_fpv_reference
from navlab.envs.pointnav.robot import (
    CAMERA_HZ,
    CONTROL_HZ,
    DiffDrive,
    Step,
    camera_due,
    drive,
    follow,
    random_actions,
    random_goal_route,
    replay,
    start_pose,
    tile_route,
    waypoints,
)
from navlab.envs.pointnav.town import (
    GROUND_CLASSES,
    ROAD_CLASSES,
    Town,
    Weather,
    check_unseen_towns,
    layout_class,
    make_town,
)
from navlab.envs.pointnav.traffic import Traffic

__all__ = [
    "CAMERA_HZ",
    "CONTROL_HZ",
    "DiffDrive",
    "GROUND_CLASSES",
    "ROAD_CLASSES",
    "Step",
    "Town",
    "Traffic",
    "Weather",
    "astar",
    "bev_goal_cell",
    "camera_due",
    "check_unseen_towns",
    "drive",
    "follow",
    "layout_class",
    "make_town",
    "path_heading",
    "random_actions",
    "random_goal_route",
    "record_fpv_bev",
    "render_bev",
    "render_fpv",
    "render_fpv_reference",
    "replay",
    "start_pose",
    "tile_route",
    "waypoints",
]
