# h7: the committed module (public step builders) reproduces M20R4's hover Jacobians, then disks at the other twelve points
SH="inner.shaper_duration=0.12 inner.shaper_box=20"
$PY h7_outer.py M20R4v $SH --taps=0.1352,0.358,0.3583,0.1557,0.0223/0.0763,0.4107,0.4787,0.0918,-0.0788 --R=4 --points=0
$PY -c "import numpy as np; a=np.load('outer_M20R4.npz'); b=np.load('outer_M20R4v.npz'); print('verify', max(float(np.abs(a['0_'+k]-b['0_'+k]).max()) for k in ('Ox','Ou','Oo','H')))"
$PY h7_eval.py M20R4c 0.12,20 --bw=4,22,22,12 --points=1,2,3,4,5,6,8,10,12,13,15,16 --full
