#!/bin/sh
# The 60 ms outer-period variants of REPORT.md (2026-12-24): outer Jacobians (outer_TAG.npz).
# Run from this folder with PYTHONPATH=$PWD:<worktree>/src, TILTROTOR_CACHE set, PY=python.
W='outer.W=[0.02,0.02,0.002,0.002,0,0,0,0,0,0]'   # halved: the shipped W leaves (30) empty at 60 ms
T60="outer.Ts=0.06 outer.rate_limit=2.5"           # rate limit per step halved with the period
SH="inner.shaper_duration=0.07 inner.shaper_box=5"  # matched shaper: span 2 T_so
R4='outer.R=[0.23668639053254437,0.17777777777777778]'
R10='outer.R=[0.5917159763313609,0.44444444444444446]'
$PY outer_variant.py T60 $T60 $SH "$W" --points=0
$PY outer_variant.py T60s14 $T60 "$W" --points=0
$PY outer_variant.py T60dg0 $T60 $SH "$W" outer.disturbance_gain=0 --points=0
$PY outer_variant.py T60n10 $T60 $SH "$W" outer.Np=10 outer.Nc=4 --points=0
$PY outer_variant.py T60rw0 $T60 $SH "$W" outer.rate_limit=0 'outer.rate_weight=[0,0]' --points=0
$PY outer_variant.py T60d0 $T60 $SH "$W" outer.delay_steps=0 --points=0
$PY outer_variant.py T60R4 $T60 $SH "$W" "$R4" --points=0
$PY outer_variant.py T60R10 $T60 $SH "$W" "$R10" --points=0
$PY outer_variant.py T60R4s $T60 "$W" "$R4" --points=0,7,9,10,11,14,17
$PY outer_variant.py T60R4w $T60 $SH "$W" "$R4" --points=0,7,8,9,10,11,14,17
