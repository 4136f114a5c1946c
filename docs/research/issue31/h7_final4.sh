# h7: the retained variant (box-20 shaper, measured taps, R x4): the points batch 4 did not fly, the
# paper scenario, then the hardware loop (candidate C at attitude 22 / yaw 12 rad/s) at the six points
SH="inner.shaper_duration=0.12 inner.shaper_box=20"
$PY h7_outer.py M20R4b $SH --taps=0.1352,0.358,0.3583,0.1557,0.0223/0.0763,0.4107,0.4787,0.0918,-0.0788 --R=4 --fly=0 --points=9,14,17
$PY -c "import numpy as np; a = dict(np.load('outer_M20R4.npz')); a.update(np.load('outer_M20R4b.npz')); np.savez('outer_M20R4all.npz', **a)"
$PY h7_eval.py M20R4all 0.12,20 --bw=4,22,22,12 --points=0,7,9,11,14,17 --full
