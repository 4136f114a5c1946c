# h7: the retained variant (M20R4) at the other twelve operating points (rho, sensor delay margin)
SH="inner.shaper_duration=0.12 inner.shaper_box=20"
$PY h7_outer.py M20R4c $SH --taps=0.1352,0.358,0.3583,0.1557,0.0223/0.0763,0.4107,0.4787,0.0918,-0.0788 --R=4 --points=1,2,3,4,5,6,8,10,12,13,15,16
$PY h7_eval.py M20R4c 0.12,20 --bw=4,22,22,12 --points=1,2,3,4,5,6,8,10,12,13,15,16
