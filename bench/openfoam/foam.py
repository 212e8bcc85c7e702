#!/usr/bin/env python3
"""OpenFOAM (pisoFoam) peer cases for dpisim's fluid benchmarks (bench/openfoam/README.md).

Subcommands (all paths explicit, nothing global):
  cavity DIR N NZ RE DT STEPS TOL   write a pisoFoam lid-driven cavity case (NZ = 1: 2D, empty z)
  rig DIR STL CELL_MM DT STEPS TOL Q_LPM INTENSITY LENGTH_MM
                                    write the test-rig case (blockMesh + snappyHexMesh dicts, kOmegaSST)
  rate LOG CELLS                    cell-steps/s of a pisoFoam log (steps 2..N-1 timed)
  profiles DIR N NZ TIME OUTDIR     centreline u(y), v(x) of a cavity result -> OUTDIR/openfoam_{u,v}.csv
  compare OUTDIR REF_DIR RE [ghia|noghia]
                                    profiles of both codes vs each other and (RE 100/400, ghia) vs Ghia
  meshcells DIR                     number of cells of a polyMesh (constant/polyMesh/owner header)
"""
import json
import math
import os
import re
import sys

HEADER = """FoamFile
{{
    version 2.0;
    format ascii;
    class {cls};
    location "{loc}";
    object {obj};
}}
"""


def write(path, cls, obj, body):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    loc = os.path.basename(os.path.dirname(path))
    with open(path, "w") as f:
        f.write(HEADER.format(cls=cls, loc=loc, obj=obj) + body)


def control_dict(d, dt, steps, extra=""):
    # One write, at the end (ascii, for the profile extraction).
    write(f"{d}/system/controlDict", "dictionary", "controlDict", f"""
application pisoFoam;
startFrom startTime;
startTime 0;
stopAt endTime;
endTime {dt * steps!r};
deltaT {dt!r};
writeControl timeStep;
writeInterval {steps};
purgeWrite 0;
writeFormat ascii;
writePrecision 10;
writeCompression off;
timeFormat general;
timePrecision 10;
runTimeModifiable false;
{extra}
""")


def fv_solution(d, tol, turbulent, non_orth=0):
    # Pressure: GAMG, each solve stops at a residual reduction of TOL (relTol), like dpisim's
    # ||r|| <= TOL ||b|| on the pressure increment; no absolute floor beyond round-off.
    turb = """
    "(k|omega)"
    {
        solver smoothSolver;
        smoother symGaussSeidel;
        tolerance 1e-8;
        relTol 0;
    }
    "(k|omega)Final" { $k; }
""" if turbulent else ""
    write(f"{d}/system/fvSolution", "dictionary", "fvSolution", f"""
solvers
{{
    p
    {{
        solver GAMG;
        smoother GaussSeidel;
        tolerance 1e-30;
        relTol {tol!r};
        maxIter 1000;
    }}
    pFinal {{ $p; }}
    U
    {{
        solver smoothSolver;
        smoother symGaussSeidel;
        tolerance 1e-8;
        relTol 0;
    }}
    UFinal {{ $U; }}
{turb}
}}
PISO
{{
    momentumPredictor yes;
    nCorrectors 2;
    nNonOrthogonalCorrectors {non_orth};
    pRefCell 0;
    pRefValue 0;
}}
""")


def fv_schemes(d, turbulent):
    # Second order in time (backward) and space; TVD van Leer for advection as in dpisim.
    turb = """
    div(phi,k) bounded Gauss limitedLinear 1;
    div(phi,omega) bounded Gauss limitedLinear 1;
""" if turbulent else ""
    write(f"{d}/system/fvSchemes", "dictionary", "fvSchemes", f"""
ddtSchemes {{ default backward; }}
gradSchemes {{ default Gauss linear; }}
divSchemes
{{
    default none;
    div(phi,U) Gauss vanLeerV;
{turb}
    div((nuEff*dev2(T(grad(U))))) Gauss linear;
}}
laplacianSchemes {{ default Gauss linear corrected; }}
interpolationSchemes {{ default linear; }}
snGradSchemes {{ default corrected; }}
wallDist {{ method meshWave; }}
""")


def transport(d, nu, turbulent):
    write(f"{d}/constant/transportProperties", "dictionary", "transportProperties", f"""
transportModel Newtonian;
nu {nu!r};
""")
    model = "RAS { RASModel kOmegaSST; turbulence on; printCoeffs off; }" if turbulent else ""
    write(f"{d}/constant/turbulenceProperties", "dictionary", "turbulenceProperties", f"""
simulationType {"RAS" if turbulent else "laminar"};
{model}
""")


def cavity(d, n, nz, re, dt, steps, tol):
    n, nz, steps = int(n), int(nz), int(steps)
    re, dt, tol = float(re), float(dt), float(tol)
    two_d = nz == 1
    zmax = 1.0 / n if two_d else 1.0
    write(f"{d}/system/blockMeshDict", "dictionary", "blockMeshDict", f"""
convertToMeters 1;
vertices ( (0 0 0) (1 0 0) (1 1 0) (0 1 0) (0 0 {zmax!r}) (1 0 {zmax!r}) (1 1 {zmax!r}) (0 1 {zmax!r}) );
blocks ( hex (0 1 2 3 4 5 6 7) ({n} {n} {nz}) simpleGrading (1 1 1) );
boundary
(
    movingWall {{ type wall; faces ( (3 7 6 2) ); }}
    fixedWalls {{ type wall; faces ( (0 4 7 3) (2 6 5 1) (1 5 4 0) {"" if two_d else "(0 3 2 1) (4 5 6 7)"} ); }}
    {"frontAndBack { type empty; faces ( (0 3 2 1) (4 5 6 7) ); }" if two_d else ""}
);
""")
    empty = "frontAndBack { type empty; }" if two_d else ""
    write(f"{d}/0/U", "volVectorField", "U", f"""
dimensions [0 1 -1 0 0 0 0];
internalField uniform (0 0 0);
boundaryField
{{
    movingWall {{ type fixedValue; value uniform (1 0 0); }}
    fixedWalls {{ type noSlip; }}
    {empty}
}}
""")
    write(f"{d}/0/p", "volScalarField", "p", f"""
dimensions [0 2 -2 0 0 0 0];
internalField uniform 0;
boundaryField
{{
    movingWall {{ type zeroGradient; }}
    fixedWalls {{ type zeroGradient; }}
    {empty}
}}
""")
    control_dict(d, dt, steps)
    fv_solution(d, tol, False)
    fv_schemes(d, False)
    transport(d, 1.0 / re, False)


def read_stl_solids(path):
    solids, cur = {}, None
    with open(path) as f:
        for line in f:
            s = line.split()
            if not s:
                continue
            if s[0] == "solid":
                cur = s[1]
                solids[cur] = []
            elif s[0] == "vertex":
                solids[cur].append(tuple(float(x) for x in s[1:4]))
    return solids


def area_normal(tris):
    ax = ay = az = a = 0.0
    for i in range(0, len(tris), 3):
        p, q, r = tris[i], tris[i + 1], tris[i + 2]
        u = [q[k] - p[k] for k in range(3)]
        v = [r[k] - p[k] for k in range(3)]
        c = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
        ax, ay, az = ax + c[0] / 2, ay + c[1] / 2, az + c[2] / 2
        a += math.sqrt(c[0] ** 2 + c[1] ** 2 + c[2] ** 2) / 2
    return a, (ax, ay, az)


def rig(d, stl, cell_mm, dt, steps, tol, q_lpm, intensity, length_mm, inlet_area_m2=None, outlet_area_m2=None):
    """The test rig: background hex mesh of CELL_MM cubes over the STL's box, snappyHexMesh
    castellated + snapped at level 0 (no refinement, no layers: the same cell size as dpisim's
    grid). Inlets at p = 0 with pressureInletOutletVelocity, the outlet a uniform velocity
    Q / A_out along its normal (dpisim's flow drive), walls no-slip with k/omega/nut wall
    functions (nut: Spalding's law, as dpisim's wall cells). k, omega uniform at the start as
    dpisim: k = 1.5 (I U)^2, omega = sqrt(k) / (C_mu^(1/4) L), U = Q / A_in."""
    cell = float(cell_mm) * 1e-3
    dt, steps, tol, q = float(dt), int(steps), float(tol), float(q_lpm) / 60000.0
    solids = read_stl_solids(stl)
    for name in ("wall", "inlet_1", "inlet_2", "outlet"):
        if name not in solids:
            sys.exit(f"{stl}: no solid '{name}' (export with dpisim geometry --stl, ascii)")
    pts = [p for t in solids.values() for p in t]
    lo = [min(p[k] for p in pts) for k in range(3)]
    hi = [max(p[k] for p in pts) for k in range(3)]
    # Box: whole cells, 0.6 cell beyond the surface on each side (like dpisim's grid, whose box
    # is rounded up to whole cells on both sides).
    nc = [math.ceil((hi[k] - lo[k]) / cell + 1.2) for k in range(3)]
    org = [0.5 * (lo[k] + hi[k]) - 0.5 * nc[k] * cell for k in range(3)]
    top = [org[k] + nc[k] * cell for k in range(3)]
    a_out_stl, n_out = area_normal(solids["outlet"])
    a_in_stl = area_normal(solids["inlet_1"])[0] + area_normal(solids["inlet_2"])[0]
    a_out = float(outlet_area_m2) if outlet_area_m2 else a_out_stl
    a_in = float(inlet_area_m2) if inlet_area_m2 else a_in_stl
    nn = math.sqrt(sum(c * c for c in n_out))
    # the outlet is a box-aligned plane (as in dpisim, whose outlet faces are one box side):
    # the uniform outflow along that axis
    ax = max(range(3), key=lambda k: abs(n_out[k]))
    u_out = [0.0, 0.0, 0.0]
    u_out[ax] = math.copysign(q / a_out, n_out[ax])
    # a point in the fluid: 1.3 cells inside the outlet's centroid (the plenum)
    oc = [sum(p[k] for p in solids["outlet"]) / len(solids["outlet"]) for k in range(3)]
    inside = [oc[k] - 1.37 * cell * n_out[k] / nn + 0.13 * cell for k in range(3)]
    u_in = q / a_in
    k0 = 1.5 * (float(intensity) * u_in) ** 2
    omega0 = math.sqrt(k0) / (0.09 ** 0.25 * float(length_mm) * 1e-3)
    os.makedirs(f"{d}/constant/triSurface", exist_ok=True)
    os.system(f"cp {stl} {d}/constant/triSurface/rig.stl")
    f = lambda v: "(" + " ".join(repr(x) for x in v) + ")"
    write(f"{d}/system/blockMeshDict", "dictionary", "blockMeshDict", f"""
convertToMeters 1;
vertices ( ({org[0]!r} {org[1]!r} {org[2]!r}) ({top[0]!r} {org[1]!r} {org[2]!r}) ({top[0]!r} {top[1]!r} {org[2]!r}) ({org[0]!r} {top[1]!r} {org[2]!r})
           ({org[0]!r} {org[1]!r} {top[2]!r}) ({top[0]!r} {org[1]!r} {top[2]!r}) ({top[0]!r} {top[1]!r} {top[2]!r}) ({org[0]!r} {top[1]!r} {top[2]!r}) );
blocks ( hex (0 1 2 3 4 5 6 7) ({nc[0]} {nc[1]} {nc[2]}) simpleGrading (1 1 1) );
boundary ( background {{ type patch; faces ( (0 4 7 3) (2 6 5 1) (1 5 4 0) (3 7 6 2) (0 3 2 1) (4 5 6 7) ); }} );
""")
    write(f"{d}/system/snappyHexMeshDict", "dictionary", "snappyHexMeshDict", f"""
castellatedMesh true;
snap true;
addLayers false;
geometry
{{
    rig.stl
    {{
        type triSurfaceMesh;
        name rig;
        regions {{ wall {{ name wall; }} inlet_1 {{ name inlet_1; }} inlet_2 {{ name inlet_2; }} outlet {{ name outlet; }} }}
    }}
}}
castellatedMeshControls
{{
    maxLocalCells 2000000;
    maxGlobalCells 4000000;
    minRefinementCells 0;
    maxLoadUnbalance 0.1;
    nCellsBetweenLevels 2;
    features ();
    refinementSurfaces
    {{
        rig
        {{
            level (0 0);
            regions
            {{
                wall {{ level (0 0); patchInfo {{ type wall; }} }}
                inlet_1 {{ level (0 0); patchInfo {{ type patch; }} }}
                inlet_2 {{ level (0 0); patchInfo {{ type patch; }} }}
                outlet {{ level (0 0); patchInfo {{ type patch; }} }}
            }}
        }}
    }}
    resolveFeatureAngle 30;
    refinementRegions {{}}
    locationInMesh {f(inside)};
    allowFreeStandingZoneFaces true;
}}
snapControls
{{
    nSmoothPatch 3;
    tolerance 2.0;
    nSolveIter 30;
    nRelaxIter 5;
    nFeatureSnapIter 10;
    implicitFeatureSnap true;
    explicitFeatureSnap false;
    multiRegionFeatureSnap true;
}}
addLayersControls
{{
    relativeSizes true; layers {{}}; expansionRatio 1.0; finalLayerThickness 0.3; minThickness 0.1;
    nGrow 0; featureAngle 60; nRelaxIter 3; nSmoothSurfaceNormals 1; nSmoothNormals 3;
    nSmoothThickness 10; maxFaceThicknessRatio 0.5; maxThicknessToMedialRatio 0.3;
    minMedialAxisAngle 90; nBufferCellsNoExtrude 0; nLayerIter 50;
}}
meshQualityControls
{{
    maxNonOrtho 65; maxBoundarySkewness 20; maxInternalSkewness 4; maxConcave 80;
    minVol 1e-13; minTetQuality 1e-15; minArea -1; minTwist 0.02; minDeterminant 0.001;
    minFaceWeight 0.05; minVolRatio 0.01; minTriangleTwist -1; nSmoothScale 4; errorReduction 0.75;
}}
mergeTolerance 1e-6;
""")
    bcs = {
        "U": ("volVectorField", "[0 1 -1 0 0 0 0]", "uniform (0 0 0)", {
            "wall": "type noSlip;",
            "inlet": "type pressureInletOutletVelocity; value uniform (0 0 0);",
            "outlet": f"type fixedValue; value uniform {f(u_out)};"}),
        "p": ("volScalarField", "[0 2 -2 0 0 0 0]", "uniform 0", {
            "wall": "type zeroGradient;",
            "inlet": "type fixedValue; value uniform 0;",
            "outlet": "type zeroGradient;"}),
        "k": ("volScalarField", "[0 2 -2 0 0 0 0]", f"uniform {k0!r}", {
            "wall": f"type kqRWallFunction; value uniform {k0!r};",
            "inlet": f"type inletOutlet; inletValue uniform {k0!r}; value uniform {k0!r};",
            "outlet": f"type inletOutlet; inletValue uniform {k0!r}; value uniform {k0!r};"}),
        "omega": ("volScalarField", "[0 0 -1 0 0 0 0]", f"uniform {omega0!r}", {
            "wall": f"type omegaWallFunction; value uniform {omega0!r};",
            "inlet": f"type inletOutlet; inletValue uniform {omega0!r}; value uniform {omega0!r};",
            "outlet": f"type inletOutlet; inletValue uniform {omega0!r}; value uniform {omega0!r};"}),
        "nut": ("volScalarField", "[0 2 -1 0 0 0 0]", "uniform 0", {
            "wall": "type nutUSpaldingWallFunction; value uniform 0;",
            "inlet": "type calculated; value uniform 0;",
            "outlet": "type calculated; value uniform 0;"}),
    }
    for field, (cls, dim, internal, bc) in bcs.items():
        write(f"{d}/0/{field}", cls, field, f"""
dimensions {dim};
internalField {internal};
boundaryField
{{
    wall {{ {bc['wall']} }}
    "inlet_.*" {{ {bc['inlet']} }}
    outlet {{ {bc['outlet']} }}
    background {{ type zeroGradient; }}
}}
""")
    control_dict(d, dt, steps)
    fv_solution(d, tol, True)
    fv_schemes(d, True)
    transport(d, 18.27e-6 / 1.16, True)
    json.dump({"cells_background": nc, "u_outlet_m_s": u_out, "outlet_area_m2": a_out, "inlet_area_m2": a_in,
               "k0": k0, "omega0": omega0, "location_in_mesh": inside}, open(f"{d}/setup.json", "w"), indent=1)
    print(f"rig case {d}: background {nc[0]}x{nc[1]}x{nc[2]} cells of {cell_mm} mm, U_out {u_out}, k0 {k0:.4g}, omega0 {omega0:.4g}")


STEP = re.compile(r"^Time = (\S+)")
EXEC = re.compile(r"^ExecutionTime = (\S+) s\s+ClockTime = (\S+) s")


def rate(log, cells):
    """(steps timed, cpu s, wall s, cell-steps/s cpu, cell-steps/s wall, p iterations/step):
    the window from the end of step 1 to the end of step N-1 (the first step warms up, the last
    one writes the fields). ExecutionTime is the process CPU time, ClockTime wall (whole s)."""
    cells = int(cells)
    ex = []
    p_its = []
    cur_p = 0
    for line in open(log):
        m = EXEC.match(line)
        if m:
            ex.append((float(m.group(1)), float(m.group(2))))
            p_its.append(cur_p)
            cur_p = 0
        m = re.search(r"Solving for p, .* No Iterations (\d+)", line)
        if m:
            cur_p += int(m.group(1))
    if len(ex) < 3:
        sys.exit(f"{log}: fewer than 3 time steps finished")
    n = len(ex) - 2
    cpu = ex[-2][0] - ex[0][0]
    wall = ex[-2][1] - ex[0][1]
    its = sum(p_its[1:-1]) / n
    return n, cpu, wall, cells * n / cpu, cells * n / wall if wall > 0 else float("nan"), its


def read_internal(path):
    text = open(path).read()
    m = re.search(r"internalField\s+nonuniform\s+List<(\w+)>\s*(\d+)\s*\(", text)
    if not m:
        sys.exit(f"{path}: no nonuniform internalField")
    count = int(m.group(2))
    body = text[m.end():]
    if m.group(1) == "vector":
        vals = re.findall(r"\(([^()]*)\)", body[: body.find("\n)\n") + 1] if "\n)\n" in body else body)[:count]
        return [tuple(float(x) for x in v.split()) for v in vals]
    return [float(x) for x in body.split(")")[0].split()[:count]]


def profiles(d, n, nz, time, outdir):
    """Centreline profiles of the blockMesh cavity (cells ordered x fastest, then y, then z):
    u on x = z = 1/2 (mean of the cells beside the plane x = 1/2, and beside z = 1/2 for even
    NZ), v on y = z = 1/2 likewise, at the cell-centre rows."""
    n, nz = int(n), int(nz)
    U = read_internal(f"{d}/{time}/U")
    if len(U) != n * n * nz:
        sys.exit(f"{d}/{time}/U: {len(U)} cells, expected {n * n * nz}")
    ks = [nz // 2 - 1, nz // 2] if nz % 2 == 0 else [nz // 2]
    mid = [n // 2 - 1, n // 2]
    cell = lambda i, j, k: U[i + n * (j + n * k)]
    h = 1.0 / n
    os.makedirs(outdir, exist_ok=True)
    with open(f"{outdir}/openfoam_u.csv", "w") as f:
        f.write("y,u\n")
        for j in range(n):
            u = sum(cell(i, j, k)[0] for i in mid for k in ks) / (2 * len(ks))
            f.write(f"{(j + 0.5) * h!r},{u!r}\n")
    with open(f"{outdir}/openfoam_v.csv", "w") as f:
        f.write("x,v\n")
        for i in range(n):
            v = sum(cell(i, j, k)[1] for j in mid for k in ks) / (2 * len(ks))
            f.write(f"{(i + 0.5) * h!r},{v!r}\n")


def read_csv(path, col=1):
    rows = [l.strip().split(",") for l in open(path) if l.strip() and not l.startswith("#")]
    return [(float(r[0]), float(r[col])) for r in rows[1:]], rows[0]


def interp(line, x):
    for (x0, v0), (x1, v1) in zip(line, line[1:]):
        if x0 <= x <= x1:
            return v0 + (x - x0) / (x1 - x0) * (v1 - v0)
    raise ValueError(x)


def compare(outdir, ref_dir, re_, ghia="ghia"):
    """Max and RMS deviation of each code's centreline profiles from Ghia (when RE is 100 or 400)
    and from each other (on the common cell-centre rows). The profiles get their wall values
    (u = 0 at y = 0, 1 at the lid; v = 0 at both walls) for interpolation."""
    out = {}
    lines = {}
    for code in ("dpisim", "openfoam"):
        u, _ = read_csv(f"{outdir}/{code}_u.csv")
        v, _ = read_csv(f"{outdir}/{code}_v.csv")
        lines[code] = ([(0.0, 0.0)] + u + [(1.0, 1.0)], [(0.0, 0.0)] + v + [(1.0, 0.0)])
    stats = lambda devs: (max(abs(x) for x in devs), math.sqrt(sum(x * x for x in devs) / len(devs)))
    a, b = lines["dpisim"], lines["openfoam"]
    out["dpisim_vs_openfoam"] = {
        "u": stats([p[1] - q[1] for p, q in zip(a[0][1:-1], b[0][1:-1])]),
        "v": stats([p[1] - q[1] for p, q in zip(a[1][1:-1], b[1][1:-1])]),
    }
    re_ = str(int(float(re_)))
    if ghia == "ghia" and re_ in ("100", "400"):
        ghia = {}
        for comp, fname in (("u", "ghia1982_u_vertical_centreline.csv"), ("v", "ghia1982_v_horizontal_centreline.csv")):
            text = open(f"{ref_dir}/{fname}").read().splitlines()
            header = text[0]
            # the row the header names as a misprint, for the Re it names
            mis = re.search(r"Re=(\d+).*?x=([0-9.]+)[^\n]*misprint", header)
            rows = [l for l in text if l and not l.startswith("#")]
            cols = rows[0].split(",")
            c = cols.index(f"{comp}_re{re_}")
            pts = []
            for r in rows[1:]:
                r = r.split(",")
                x = float(r[0])
                if mis and mis.group(1) == re_ and abs(x - float(mis.group(2))) < 1e-6:
                    continue
                if 0.0 < x < 1.0:
                    pts.append((x, float(r[c])))
            ghia[comp] = pts
        for code in ("dpisim", "openfoam"):
            u_line, v_line = lines[code]
            out[f"{code}_vs_ghia"] = {
                "u": stats([interp(u_line, x) - g for x, g in ghia["u"]]),
                "v": stats([interp(v_line, x) - g for x, g in ghia["v"]]),
            }
    for k, v in out.items():
        print(f"COMPARE {k}: u max {v['u'][0]:.4f} rms {v['u'][1]:.4f}; v max {v['v'][0]:.4f} rms {v['v'][1]:.4f}")
    json.dump(out, open(f"{outdir}/compare.json", "w"), indent=1)


def meshcells(d):
    text = open(f"{d}/constant/polyMesh/owner").read(2000)
    m = re.search(r"nCells:\s*(\d+)", text)
    print(m.group(1))


if __name__ == "__main__":
    cmd, args = sys.argv[1], sys.argv[2:]
    if cmd == "cavity":
        cavity(*args)
    elif cmd == "rig":
        rig(*args)
    elif cmd == "rate":
        n, cpu, wall, rc, rw, its = rate(*args)
        print(f"OPENFOAM timed_steps {n} cpu_s {cpu:.3f} wall_s {wall:.0f} cell_steps_per_s_cpu {rc:.4e} cell_steps_per_s_wall {rw:.4e} p_its_per_step {its:.2f}")
    elif cmd == "profiles":
        profiles(*args)
    elif cmd == "compare":
        compare(*args)
    elif cmd == "meshcells":
        meshcells(*args)
    else:
        sys.exit(__doc__)
