// Test-only (tests/test_dvc_plots.py): what each vega view drew, written onto <body> as JSON: per plot, the fill
// of every series' marks (datum.field), how close the nearest point comes to the plot's frame and where bars end.
(function(){
var embed=window.vegaEmbed,pending=[];
window.vegaEmbed=function(el,spec,opts){var p=embed(el,spec,opts);pending.push([el,p]);return p;};
window.addEventListener("load",function(){Promise.all(pending.map(function(e){return e[1];})).then(function(results){
 var out={};
 results.forEach(function(res,k){var view=res.view,w=view.width(),h=view.height(),fills={},edge=1e9,points=0,bottom=null;
  (function walk(node){if(!node||!node.items){return;}node.items.forEach(function(it){
   if(node.marktype&&(node.marktype==="symbol"||node.marktype==="rect")&&it.datum&&it.datum.field!==undefined){
    (fills[it.datum.field]=fills[it.datum.field]||{})[it.fill]=1;
    if(node.marktype==="symbol"){points++;edge=Math.min(edge,it.x,it.y,w-it.x,h-it.y);}
    if(node.marktype==="rect"){bottom=Math.max(bottom,it.y+it.height);}}
   if(it.items){it.items.forEach(walk);}});})(view.scenegraph().root);
  var series={};Object.keys(fills).forEach(function(f){series[f]=Object.keys(fills[f]);});
  out[pending[k][0].replace("#","")]={series:series,points:points,edge:points?edge:null,bottom:bottom,height:h};});
 document.body.setAttribute("data-plots",JSON.stringify(out));});});
})();
