#version 330 core
// Triangle-id pass (meshedup.render.pyrender_backend): the index of the triangle within the
// draw call (= the mesh's face index for one indexed primitive) plus one, packed into 24-bit
// RGB; 0 is the background. Exact: each byte b is written as b / 255 into an 8-bit target.
out vec4 frag_color;

void main()
{
    int id = gl_PrimitiveID + 1;
    frag_color = vec4(float((id >> 16) & 255), float((id >> 8) & 255), float(id & 255), 255.0) / 255.0;
}
