// The pill (stadium) of fem_morph.meshing.Pill: total length L along x, height H (the
// paper's channel: 4 and 2), a rectangle with two half-disks, meshed as fem_morph meshes it
// (see disk.geo). Physical groups: surface 1, boundary 1.
//   gmsh -2 pill.geo -setnumber L 4 -setnumber H 2 -setnumber N 2000
SetFactory("OpenCASCADE");
DefineConstant[ L = {4.0, Name "length"}, H = {2.0, Name "height"},
                N = {2000, Name "triangles"} ];
r = H / 2;
c = (L - H) / 2;
h = Sqrt(4 * ((L - H) * H + Pi * r^2) / (Sqrt(3) * N));
Rectangle(1) = {-c, -r, 0, 2 * c, 2 * r};
Disk(2) = {-c, 0, 0, r, r};
Disk(3) = {c, 0, 0, r, r};
s() = BooleanUnion{ Surface{1}; Delete; }{ Surface{2, 3}; Delete; };
Physical Surface(1) = {s(0)};
Physical Curve(1) = Abs(Boundary{ Surface{s(0)}; });
Mesh.MeshSizeMin = 0.7 * h;
Mesh.MeshSizeMax = h;
Mesh.MeshSizeFromCurvature = 0;
Mesh.MeshSizeExtendFromBoundary = 1;
Mesh.Algorithm = 6;
