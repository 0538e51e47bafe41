#version 330 core
// Triangle-id pass (meshedup.render.pyrender_backend): position, and the id colour of the
// triangle's provoking vertex (flat: not interpolated).
layout(location = 0) in vec3 position;
layout(location = COLOR_0_LOC) in vec4 color_0;
layout(location = INST_M_LOC) in mat4 inst_m;

uniform mat4 M;
uniform mat4 V;
uniform mat4 P;

flat out vec4 id_colour;

void main()
{
    id_colour = color_0;
    gl_Position = P * V * M * inst_m * vec4(position, 1.0);
}
