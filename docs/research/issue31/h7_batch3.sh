# h7: knobs against the held -z load swing (1 Hz), variant M20 (box-20 shaper, measured taps), yaw 12 rad/s inside
SH="inner.shaper_duration=0.12 inner.shaper_box=20"
QG='outer.Q=[0.25,0.25,2.0264236728467555,2.0264236728467555,0.25,0.25,0.11257909293593083,0.11257909293593083,10.0,10.0]'
$PY h7_outer.py M20R05 $SH --taps=0.1352,0.358,0.3583,0.1557,0.0223/0.0763,0.4107,0.4787,0.0918,-0.0788 --R=0.5 --points=0,7,11 && $PY h7_eval.py M20R05 0.12,20 --bw=4,20,20,12 --points=0,7,11
$PY h7_outer.py M20qg $SH "$QG" --taps=0.1352,0.358,0.3583,0.1557,0.0223/0.0763,0.4107,0.4787,0.0918,-0.0788 --points=0,7,11 && $PY h7_eval.py M20qg 0.12,20 --bw=4,20,20,12 --points=0,7,11
