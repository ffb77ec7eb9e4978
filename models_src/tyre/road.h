/* Road of the tyre FMU: a profile file (x, z, optional friction scale), its lookup, and the
 * enveloping of the profile by an elliptical cam (the tandem-cam contact of model.c uses two).
 * Pure C, no FMI: tests/test_tyre_road.py compiles this file alone and calls it through ctypes. */
#ifndef TYRE_ROAD_H
#define TYRE_ROAD_H

#include <stddef.h>

#include "tyre_api.h"

typedef struct Road Road;

/* Load a profile file: '#' comments and blank lines skipped; 2 or 3 numbers per line separated
 * by commas, semicolons or white space (x [m] strictly increasing, z [m], optional friction
 * scale >= 0, the same count on every line).  Returns 0 and *out on success (msg: a one-line
 * summary), -1 on failure (*out = NULL, msg: what is wrong, naming the line). */
TYRE_API int road_load(const char *path, Road **out, char *msg, size_t msg_size);
TYRE_API void road_free(Road *r);

TYRE_API size_t road_points(const Road *r);
TYRE_API double road_x_first(const Road *r);
TYRE_API double road_x_last(const Road *r);

/* Height, slope and friction scale at x: linear interpolation, flat (end values) beyond the ends.
 * r == NULL is the flat road z = 0 with friction scale 1. */
TYRE_API void road_point(const Road *r, double x, double *z, double *slope, double *mu);
/* The same result, for a caller moving along the road: the segment of its last call is tried first. */
TYRE_API void road_point_near(Road *r, double x, double *z, double *slope, double *mu);

/* Cam of semi-axes ae (along the road), be (normal), superellipse order ce >= 1.2, lower contour
 * E(u) = be (1 - (1 - |u/ae|^ce)^(1/ce)).  road_set_cam prepares per-segment tables (cheap if
 * the shape is unchanged); road_cam_height gives the height h of the cam's lowest point when it
 * rests on the profile with its centre at xc, h = max_{|u| <= ae} [z(xc + u) - E(u)], and dh/dxc. */
TYRE_API void road_set_cam(Road *r, double ae, double be, double ce);
TYRE_API void road_cam_height(const Road *r, double xc, double *h, double *dh);
/* The same result (the same maximum of the same candidates) in tens of instructions: the full search
 * above runs once per point of a grid of the cam centre, spaced by the mean node spacing, to find
 * where the cam rests there (kept in r, filled on demand); between two grid points the resting
 * point lies among the nodes between those two, and only they are searched (road.c). */
TYRE_API void road_cam_height_grid(Road *r, double xc, double *h, double *dh);

#endif
