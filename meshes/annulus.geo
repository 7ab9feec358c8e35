// The annulus of fem_morph.meshing.Annulus (r_in < r < r_out), meshed as fem_morph meshes
// it (see disk.geo). Physical groups: surface 1, outer boundary 1, inner boundary 2.
//   gmsh -2 annulus.geo -setnumber r_in 0.1 -setnumber r_out 1 -setnumber N 2000
SetFactory("OpenCASCADE");
DefineConstant[ r_in = {0.1, Name "inner radius"}, r_out = {1.0, Name "outer radius"},
                N = {2000, Name "triangles"} ];
h = Sqrt(4 * Pi * (r_out^2 - r_in^2) / (Sqrt(3) * N));
Disk(1) = {0, 0, 0, r_out, r_out};
Disk(2) = {0, 0, 0, r_in, r_in};
s() = BooleanDifference{ Surface{1}; Delete; }{ Surface{2}; Delete; };
e = 1e-6 + r_in;
inner() = Curve In BoundingBox{ -e, -e, -1, e, e, 1 };
outer() = Abs(Boundary{ Surface{s(0)}; });
outer() -= inner();
Physical Surface(1) = {s(0)};
Physical Curve(1) = {outer()};
Physical Curve(2) = {inner()};
Mesh.MeshSizeMin = 0.7 * h;
Mesh.MeshSizeMax = h;
Mesh.MeshSizeFromCurvature = 0;
Mesh.MeshSizeExtendFromBoundary = 1;
Mesh.Algorithm = 6;
