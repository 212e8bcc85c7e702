//! Fluid solver: incompressible, volume-averaged RANS (k-omega SST) on the Cartesian grid with
//! embedded boundaries (DESIGN.md §4). Not implemented yet: `dpisim run` refuses cases that need
//! it and says so (issue "Fluid solver").
