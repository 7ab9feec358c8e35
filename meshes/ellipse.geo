// The ellipse of fem_morph.meshing.Ellipse (semi-axes a along x, b along y), meshed as
// fem_morph meshes it (see disk.geo). Physical groups: surface 1, boundary 1.
//   gmsh -2 ellipse.geo -setnumber a 1 -setnumber b 0.5 -setnumber N 2000
SetFactory("OpenCASCADE");
DefineConstant[ a = {1.0, Name "semi-axis x"}, b = {0.5, Name "semi-axis y"},
                N = {2000, Name "triangles"} ];
h = Sqrt(4 * Pi * a * b / (Sqrt(3) * N));
s = news;
If (a >= b)
  Disk(s) = {0, 0, 0, a, b};
Else
  // OpenCASCADE wants the major axis along x: build it so and turn it a quarter
  Disk(s) = {0, 0, 0, b, a};
  Rotate { {0, 0, 1}, {0, 0, 0}, Pi / 2 } { Surface{s}; }
EndIf
Physical Surface(1) = {s};
Physical Curve(1) = Abs(Boundary{ Surface{s}; });
Mesh.MeshSizeMin = 0.7 * h;
Mesh.MeshSizeMax = h;
Mesh.MeshSizeFromCurvature = 0;
Mesh.MeshSizeExtendFromBoundary = 1;
Mesh.Algorithm = 6;
