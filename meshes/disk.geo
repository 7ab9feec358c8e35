// The flat disk of fem_morph.meshing.Disk (radius R, centre (0, 0)), meshed as fem_morph
// meshes it: OpenCASCADE geometry, Frontal-Delaunay triangles of size 0.7 h to h, where
// h = sqrt(4 area / (sqrt(3) N)) gives about N near-equilateral triangles.
//   gmsh -2 disk.geo -setnumber R 1 -setnumber N 2000 -o disk.msh
// Physical groups as fem_morph tags them: surface 1, outer boundary 1.
SetFactory("OpenCASCADE");
DefineConstant[ R = {1.0, Name "radius"}, N = {2000, Name "triangles"} ];
h = Sqrt(4 * Pi * R^2 / (Sqrt(3) * N));
s = news;
Disk(s) = {0, 0, 0, R, R};
Physical Surface(1) = {s};
Physical Curve(1) = Abs(Boundary{ Surface{s}; });
Mesh.MeshSizeMin = 0.7 * h;
Mesh.MeshSizeMax = h;
Mesh.MeshSizeFromCurvature = 0;
Mesh.MeshSizeExtendFromBoundary = 1;
Mesh.Algorithm = 6;
