"""A creep at half the realistic twin's yield stress under `auto`: how close the hold force stays, and J(t) against its closed form.

Prints the controller's phase, the largest |f − hold| from 30 ms after the load on (with the
band max(5 % of the load, 3σ noise)), and J(t) at 0.1, 1 and 10 s beside the fibril's linear
viscoelastic closed form. Run: `.venv/bin/python benchmarks/creep_hold.py` (about a minute).
"""
import numpy as np
from app.loop.tick import ClosedLoop, StrainReference, run_offline
from app.control_plan import plan_controller
from app.simulation import fibril_twin, toe_end_force_n
from app.loop import COL, Ring
from app.analysis.creep import analyze_creep
from controller import ControllerSettings, build_controller, creep
from hardware.sim import SimulatedRig
from hardware.sim.fibril_analytic import creep_compliance_per_pa
twin=fibril_twin(200e-9,50e-6,300e6,5.0,noise=True); fib=twin.realistic
hold=0.5*fib.yield_stress_pa*fib.area_m2; pre=toe_end_force_n(twin)
prog=creep(pre,1.0,hold,0.005,30.0)
rig=SimulatedRig(twin); rig.open(); rig.plant.reset(rig.plant.rest_position_m(pre))
st=plan_controller(ControllerSettings(),fib.diameter_m,fib.length_m,5.0,prog)
ctrl=build_controller(st,1e-3,0,100e-6); n=int(round(prog.duration_s/1e-3))
rows=run_offline(ClosedLoop(rig,ctrl,prog,Ring(n),StrainReference(fib.length_m,5.0)))
t,f,x=rows[:,COL['t_s']],rows[:,COL['f_n']],rows[:,COL['x_p_m']]
res=analyze_creep(t,f,x,prog,diameter_m=fib.diameter_m,length_m=fib.length_m,kc_n_per_m=5.0)
print(ctrl.phase, 'hold', hold*1e6, 'uN')
after=t>=1.0+0.005+0.03
print('max |f-hold| after 30 ms [nN]', np.max(np.abs(f[after]-hold))*1e9, 'band', max(0.05*(hold-pre),9e-9)*1e9)
print(res.compliance_at)
lin=fib.linear_viscoelastic()
for k,v in res.compliance_at.items():
    print(k, v)
print('model J(t) (linear VE closed form) at 0.1,1,10 s [1/GPa]:', [float(creep_compliance_per_pa(lin,[tt])[0])*1e9 for tt in (0.1,1,10)])
