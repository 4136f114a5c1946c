# h7: R x2 and x4 on variant M20 (box-20 shaper, measured taps), yaw 12 rad/s inside
SH="inner.shaper_duration=0.12 inner.shaper_box=20"
$PY h7_outer.py M20R2 $SH --taps=0.1352,0.358,0.3583,0.1557,0.0223/0.0763,0.4107,0.4787,0.0918,-0.0788 --R=2 --points=0,7,11 && $PY h7_eval.py M20R2 0.12,20 --bw=4,20,20,12 --points=0,7,11
$PY h7_outer.py M20R4 $SH --taps=0.1352,0.358,0.3583,0.1557,0.0223/0.0763,0.4107,0.4787,0.0918,-0.0788 --R=4 --points=0,7,11 && $PY h7_eval.py M20R4 0.12,20 --bw=4,20,20,12 --points=0,7,11
