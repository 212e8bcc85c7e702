# Independent evaluation of the published force laws (reference formulas, written from scratch).
from math import *
rho, mu = 1.16, 18.27e-6
def norm(v): return sqrt(sum(x*x for x in v))
def cross(a,b): return (a[1]*b[2]-a[2]*b[1], a[2]*b[0]-a[0]*b[2], a[0]*b[1]-a[1]*b[0])
def Vs(d): return pi*d**3/6
def difelice(U,d,e):
    if U==0:  # limit: Cd U -> 4.8^2 mu/(e rho d), chi -> 3.7
        return 0.125*4.8**2*mu/(e*rho*d)*rho*pi*d*d*e**(2-3.7)
    Re=e*rho*d*U/mu; Cd=(0.63+4.8/sqrt(Re))**2; chi=3.7-0.65*exp(-(1.5-log10(Re))**2/2)
    return 0.125*Cd*rho*pi*d*d*e**(2-chi)*U
def gidaspow(U,d,e):
    if e>0.8:
        if U==0: CdU=24*mu/(e*rho*d)
        else:
            Re=e*rho*d*U/mu; CdU=24/Re*(1+0.15*Re**0.687)*U
        return Vs(d)*0.75*rho*CdU*e**(-1.65)/d
    return Vs(d)*(150*(1-e)*mu/(e*d*d)+1.75*rho*U/d)
def kochhill(U,d,e):
    phi=1-e; Re=e*rho*d*U/mu
    if phi<0.4:
        F0=(1+3*sqrt(phi/2)+135/64*phi*(log(phi) if phi>0 else 0)+16.14*phi)/(1+0.681*phi-8.48*phi**2+8.16*phi**3)
    else: F0=10*phi/e**3
    F3=0.0673+0.212*phi+0.0232/e**5
    return Vs(d)*18*mu*e*(e*(F0+0.5*F3*Re))/d**2
def schiller(U,d,e):
    Re=rho*d*U/mu
    if U==0: return 3*pi*mu*d
    Cd = 24/Re*(1+0.15*Re**0.687) if Re<1000 else 0.44
    return 0.125*Cd*rho*pi*d*d*U
d=283e-6
cases=[]
for e in [0.45,0.8,0.85,1.0]:
    for U in [0.0,0.002,0.1,2.0,40.0,80.0]:
        cases.append((e,U))
direction=(0.6,-0.48,0.64)  # unit vector
print("// (eps, slip speed m/s, Di Felice, Gidaspow, Koch-Hill, Schiller-Naumann) beta_p kg/s, d = 283 um")
for e,U in cases:
    print("    (%r, %r, %.17e, %.17e, %.17e, %.17e)," % (e,U,difelice(U,d,e),gidaspow(U,d,e),kochhill(U,d,e),schiller(U,d,e)))
# lifts
def saffman(Ur,w,d):
    U=norm(Ur); W=norm(w)
    Re=rho*d*U/mu; Rew=rho*W*d*d/mu; beta=Rew/(2*Re); alpha=0.3314*sqrt(beta)
    f=(1-alpha)*exp(-0.1*Re)+alpha if Re<40 else 0.0524*sqrt(beta*Re)
    Cl=3*6.46*f/(2*pi*sqrt(Rew))
    c=cross(Ur,w); return tuple(Vs(d)*rho*Cl*x for x in c)
def magnus(Ur,wf,wp,d):
    Om=tuple(0.5*a-b for a,b in zip(wf,wp)); U=norm(Ur); O=norm(Om); r=d/2
    Re=rho*d*U/mu; c=cross(Om,Ur)
    if Re<0.1: return tuple(pi*r**3*rho*x for x in c)
    Rer=O*d*d*rho/mu
    C=0.45+(Rer/Re-0.45)*exp(-0.05684*Rer**0.4*Re**0.3)
    return tuple(0.5*rho*pi*r*r*C*U*x/O for x in c)
print("// Saffman-Mei: (slip, vorticity, force)")
for Ur,w in [((0.3,0.1,-0.2),(0.0,0.0,150.0)),((2.0,-1.0,0.5),(40.0,300.0,-20.0)),((30.0,2.0,0.0),(0.0,-500.0,900.0))]:
    print("    (%r, %r, [%.17e, %.17e, %.17e])," % ((Ur,w)+saffman(Ur,w,d)))
print("// Magnus: (slip, vorticity, spin, force)")
for Ur,wf,wp in [((0.003,0.001,0.0),(0.0,0.0,20.0),(0.0,100.0,0.0)),((0.5,0.2,-0.1),(10.0,0.0,0.0),(0.0,0.0,800.0)),((8.0,0.0,1.0),(0.0,300.0,0.0),(2000.0,-500.0,100.0))]:
    print("    (%r, %r, %r, [%.17e, %.17e, %.17e])," % ((Ur,wf,wp)+magnus(Ur,wf,wp,d)))
for Ur,wf,wp in [((0.003,0.001,0.0),(0.0,0.0,20.0),(0.0,100.0,0.0))]:
    print("// Re", rho*d*norm(Ur)/mu)
