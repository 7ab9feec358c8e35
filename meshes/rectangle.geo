// The rectangle of fem_morph.meshing.Rectangle (length along x, height along y, centred on
// the origin), meshed as fem_morph meshes it (see disk.geo). Physical groups: surface 1,
// boundary 1.
//   gmsh -2 rectangle.geo -setnumber L 2 -setnumber H 1 -setnumber N 2000
SetFactory("OpenCASCADE");
DefineConstant[ L = {2.0, Name "length"}, H = {1.0, Name "height"},
                N = {2000, Name "triangles"} ];
h = Sqrt(4 * L * H / (Sqrt(3) * N));
s = news;
Rectangle(s) = {-L / 2, -H / 2, 0, L, H};
Physical Surface(1) = {s};
Physical Curve(1) = Abs(Boundary{ Surface{s}; });
Mesh.MeshSizeMin = 0.7 * h;
Mesh.MeshSizeMax = h;
Mesh.MeshSizeFromCurvature = 0;
Mesh.MeshSizeExtendFromBoundary = 1;
Mesh.Algorithm = 6;
